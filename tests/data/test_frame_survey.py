"""The frame survey: what moves between consecutive frames and how big it is, on synthetic frames and on
tiny LeRobotDatasets (PNG frames in parquet, and video)."""

from __future__ import annotations

import numpy as np
import pytest

from idbf_lr.data.frame_survey import survey_dataset, survey_frames

SIZE = 96


def disc_frame(centre: np.ndarray, diameter: float, size: int = SIZE) -> np.ndarray:
    """(size, size, 3) uint8: a bright disc of ``diameter`` px at ``centre`` (row, col) px on a dark floor."""
    rows, cols = np.mgrid[:size, :size] + 0.5
    image = np.full((size, size, 3), 30, dtype=np.uint8)
    image[np.hypot(rows - centre[0], cols - centre[1]) <= diameter / 2] = (250, 120, 40)
    return image


def square_frame(corner: np.ndarray, side: int = 12, size: int = SIZE) -> np.ndarray:
    image = np.full((size, size, 3), 30, dtype=np.uint8)
    row, col = np.asarray(corner, dtype=int)
    image[row : row + side, col : col + side] = (250, 200, 40)
    return image


def pairs(render, starts: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    moved = [render(s + d) for s, d in zip(starts, steps, strict=True)]
    return np.stack([render(s) for s in starts]), np.stack(moved)


def test_a_3_px_disc_moving_on_a_96_px_image_reports_3_px() -> None:
    rng = np.random.default_rng(0)
    starts = rng.uniform(10, 86, size=(60, 2)) // 1 + 0.5  # disc centres on pixel centres
    steps = rng.choice([-4.0, -3.0, 3.0, 4.0], size=(60, 2))
    survey = survey_frames(*pairs(lambda c: disc_frame(c, 3.0), starts, steps))
    assert survey.moves and survey.pairs == survey.moving_pairs == 60
    assert survey.image_size == (SIZE, SIZE) and survey.blobs == 120  # the disc in both frames of each pair
    assert 2.5 <= survey.small_blob_px <= 4.0 and 2.5 <= survey.median_blob_px <= 4.0
    assert survey.moving_fraction < 0.005  # two 3 px discs of 96 x 96 px
    assert "moving blobs ~3" in survey.describe()


def test_a_slow_object_reports_its_size_not_the_sliver_its_edges_sweep() -> None:
    rng = np.random.default_rng(1)
    starts = rng.integers(10, 70, size=(40, 2))
    steps = rng.choice([-1, 1], size=(40, 2))  # 1 px a frame: the change mask holds 1 px wide edges
    survey = survey_frames(*pairs(square_frame, starts, steps))
    equivalent = np.sqrt(4 * 12 * 12 / np.pi)
    assert survey.small_blob_px == pytest.approx(equivalent, rel=0.05)
    assert survey.moving_fraction < 48 / SIZE**2  # the edges alone changed


def test_the_smallest_blob_is_the_small_mover_beside_a_big_one() -> None:
    rng = np.random.default_rng(2)

    def scene(state: np.ndarray) -> np.ndarray:  # a 3 px disc and a 20 px disc, both moving
        image = disc_frame(state[:2], 3.0)
        big = disc_frame(state[2:], 20.0)
        return np.where(big != 30, big, image).astype(np.uint8)

    starts = np.concatenate([rng.uniform(5, 40, size=(50, 2)), rng.uniform(60, 80, size=(50, 2))], axis=1)
    survey = survey_frames(*pairs(scene, starts // 1 + 0.5, rng.choice([-4.0, 4.0], size=(50, 4))))
    # Weighted by moving pixels, the big disc is most of what moves: the median is its size, the 10 %
    # quantile the small disc's.
    assert survey.small_blob_px < 4.5 and survey.median_blob_px > 15


def test_frames_where_nothing_moves_report_no_blob() -> None:
    frames = np.stack([disc_frame(np.array([40.5, 40.5]), 6.0)] * 5)
    survey = survey_frames(frames, frames)
    assert not survey.moves and survey.small_blob_px is None and survey.moving_fraction == 0.0
    assert "nothing moved" in survey.describe()


def test_frame_stacks_that_do_not_pair_up_are_refused() -> None:
    with pytest.raises(ValueError, match="two equal"):
        survey_frames(np.zeros((3, 8, 8, 3)), np.zeros((2, 8, 8, 3)))


def disc_dataset(
    root,
    use_videos: bool,
    size: int = SIZE,
    episodes: int = 3,
    frames: int = 10,
    file_mb: float | None = None,
):
    """A LeRobotDataset of a 3 px disc crossing the image, 4 px a frame, with a 2-D state (``file_mb``: the
    size at which a new parquet file starts)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    kind = "video" if use_videos else "image"
    features = {
        "observation.image": {
            "dtype": kind,
            "shape": (size, size, 3),
            "names": ["height", "width", "channels"],
        },
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    dataset = LeRobotDataset.create("me/disc", 10, features, root=root, use_videos=use_videos)
    if file_mb is not None:
        dataset.meta.update_chunk_settings(data_files_size_in_mb=file_mb)
    for episode in range(episodes):
        for t in range(frames):
            centre = np.array([4.5 + (5 * episode) % (size - 8), 8.5 + 4 * t])
            dataset.add_frame(
                {
                    "observation.image": disc_frame(centre, 3.0, size),
                    "observation.state": (centre / size).astype(np.float32),
                    "action": np.zeros(2, dtype=np.float32),
                    "task": "cross",
                }
            )
        dataset.save_episode()
    dataset.finalize()
    return root


@pytest.fixture(scope="module")
def small_robot_dataset(tmp_path_factory):
    return disc_dataset(tmp_path_factory.mktemp("survey") / "disc", use_videos=False)


def test_a_dataset_survey_samples_pairs_within_episodes(small_robot_dataset) -> None:
    survey = survey_dataset("me/disc", small_robot_dataset, "observation.image", pairs=12)
    assert survey.pairs == survey.moving_pairs == 12  # never a pair across an episode's end
    assert 2.5 <= survey.small_blob_px <= 4.0
    again = survey_dataset("me/disc", small_robot_dataset, "observation.image", pairs=12)
    assert again == survey  # seeded: the same dataset gets the same survey


def test_a_dataset_of_many_parquet_files_is_surveyed_from_a_few(tmp_path, monkeypatch) -> None:
    from idbf_lr.data import frame_survey

    root = disc_dataset(tmp_path / "files", use_videos=False, size=32, episodes=6, frames=5, file_mb=1e-5)
    assert len(list((root / "data").rglob("*.parquet"))) == 6  # one episode a file
    read = []
    original = frame_survey._parquet_frames
    monkeypatch.setattr(
        frame_survey, "_parquet_frames", lambda *args: read.append(args[2]) or original(*args)
    )
    survey = survey_dataset("me/disc", root, "observation.image", pairs=20)
    episodes = set(read[0] // 5)
    assert len(episodes) == frame_survey.MAX_PARQUET_FILES and {0, 5} <= episodes  # spread over the files
    assert survey.pairs == survey.moving_pairs == 20 and 2.5 <= survey.small_blob_px <= 4.0


def test_a_video_dataset_is_surveyed_through_its_decoder(tmp_path) -> None:
    root = disc_dataset(tmp_path / "video", use_videos=True, size=32, episodes=2, frames=6)
    survey = survey_dataset("me/disc", root, "observation.image", pairs=6)
    assert survey.moving_pairs == 6 and 2.0 <= survey.small_blob_px <= 5.0  # lossy video blurs the edges


def test_an_unknown_camera_is_named(small_robot_dataset) -> None:
    with pytest.raises(ValueError, match="no camera 'observation.images.top'"):
        survey_dataset("me/disc", small_robot_dataset, "observation.images.top")
