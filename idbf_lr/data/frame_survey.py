"""A quick look at a dataset's camera frames: what moves between consecutive frames, and how big it is.

Data flow: **dataset** -> recipe. ``idbf-lr train`` without ``--env`` sizes the world model from this
(``idbf_lr.recipes.dataset_recipe``: how far the image may be pooled, keypoint or conv encoder). It reads
a few hundred frames of the local dataset, offline, and never trains, caches or writes anything.

The survey samples pairs of consecutive frames ``(I_t, I_{t+1})``, one pair per episode as far as the
episodes go. A pixel *changes* where ``max_c |I_{t+1} - I_t| > change_threshold`` (images in [0, 1]). The
*background* is the per-pixel median of every sampled frame; a pixel of a frame is *foreground* where it
differs from the background by more than the same threshold. A *moving blob* is a connected component
(8-connected, ``scipy.ndimage.label``) of a frame's foreground that holds a changed pixel of its pair:
the whole object that moved, not only the sliver its edges swept (which is all a slow object shows in
the change mask). Its size is the equivalent diameter ``sqrt(4 area / pi)`` in px of the full image.
Blobs under ``MIN_BLOB_AREA`` px are left out: anti-aliased edges, compression noise and the fragments a
moving camera leaves. The smallest thing that moves is a low quantile over the blobs; how compact the
motion is, the median over the moving pixels (each blob weighted by its area).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SMALL_BLOB_QUANTILE = 0.1  # the "smallest" moving blob: robust to a few fragments cut by walls or edges
MIN_BLOB_AREA = 4  # px; a 3 px disc covers 7 to 9
MAX_PARQUET_FILES = 4  # of an image dataset, so a survey costs the same on a big dataset


@dataclass(frozen=True)
class FrameSurvey:
    """What moves in a camera's frames.

    Attributes:
        image_size: ``(H, W)`` px of the camera.
        pairs: consecutive-frame pairs sampled; moving_pairs: those in which some pixel changed.
        moving_fraction: the mean fraction of the image's pixels that change between consecutive frames.
        blobs: moving blobs of at least ``MIN_BLOB_AREA`` px measured (over both frames of every pair).
        small_blob_px: the ``SMALL_BLOB_QUANTILE`` quantile of their equivalent diameters, px (None: nothing
            moved); median_blob_px: the median diameter over the moving pixels (blobs weighted by area).
        change_threshold: the per-pixel change (images in [0, 1]) above which a pixel counts as changed.
    """

    image_size: tuple[int, int]
    pairs: int
    moving_pairs: int
    moving_fraction: float
    blobs: int
    small_blob_px: float | None
    median_blob_px: float | None
    change_threshold: float

    @property
    def moves(self) -> bool:
        """Something moved in the sampled pairs."""
        return self.small_blob_px is not None

    def describe(self) -> str:
        """One line with the survey's figures."""
        h, w = self.image_size
        head = f"{self.pairs} frame pairs at {h} x {w} px"
        if not self.moves:
            return (
                f"{head}: nothing moved (no blob of {MIN_BLOB_AREA} px or more changed by more than "
                f"{self.change_threshold})"
            )
        return (
            f"{head}: {100 * self.moving_fraction:.2g} % of the image moves per frame; moving blobs "
            f"~{self.small_blob_px:.1f} px ({100 * SMALL_BLOB_QUANTILE:.0f} % quantile of {self.blobs}; "
            f"median over the moving pixels {self.median_blob_px:.1f} px)"
        )


def survey_frames(first: np.ndarray, second: np.ndarray, change_threshold: float = 0.1) -> FrameSurvey:
    """Survey pairs of consecutive frames ``first[i] -> second[i]``: ``(N, H, W, C)`` uint8 or floats in [0, 1].

    Raises:
        ValueError: the two stacks differ in shape, are empty or are not ``(N, H, W, C)``.
    """
    from scipy import ndimage

    first, second = _as_unit(first), _as_unit(second)
    if first.shape != second.shape or first.ndim != 4 or len(first) == 0:
        raise ValueError(
            f"frame pairs must be two equal (N, H, W, C) stacks with N >= 1, got {first.shape} and {second.shape}"
        )
    background = np.median(np.concatenate([first, second]), axis=0)
    connectivity = np.ones((3, 3), dtype=bool)
    areas: list[int] = []
    fractions = []
    for a, b in zip(first, second, strict=True):
        changed = np.abs(b - a).max(axis=-1) > change_threshold
        fractions.append(changed.mean())
        if not changed.any():
            continue
        for frame in (a, b):
            labels, _ = ndimage.label(
                np.abs(frame - background).max(axis=-1) > change_threshold, connectivity
            )
            moving = np.unique(labels[changed & (labels > 0)])
            areas += np.bincount(labels.ravel())[moving].tolist()
    area = np.asarray([a for a in areas if a >= MIN_BLOB_AREA], dtype=np.int64)
    diameter = np.sqrt(4.0 * area / np.pi)
    return FrameSurvey(
        image_size=(int(first.shape[1]), int(first.shape[2])),
        pairs=len(first),
        moving_pairs=int(sum(f > 0 for f in fractions)),
        moving_fraction=float(np.mean(fractions)),
        blobs=len(area),
        small_blob_px=float(np.quantile(diameter, SMALL_BLOB_QUANTILE)) if area.size else None,
        median_blob_px=float(np.median(np.repeat(diameter, area))) if area.size else None,
        change_threshold=change_threshold,
    )


def survey_dataset(
    repo_id: str,
    root: str | Path,
    image_key: str,
    pairs: int = 200,
    seed: int = 0,
    change_threshold: float = 0.1,
) -> FrameSurvey:
    """Survey ``pairs`` consecutive-frame pairs of camera ``image_key`` of the LeRobotDataset at ``root``.

    Pairs are spread over the episodes (a shuffled episode order, one random ``t`` each, round again when
    there are fewer episodes than pairs), drawn with ``seed`` so the same dataset gets the same survey.
    Image datasets are read straight from their parquet files, from the episodes of at most
    ``MAX_PARQUET_FILES`` of them spread over the dataset (each file read is read whole); video datasets
    through ``LeRobotDataset`` (pyav).

    Raises:
        ValueError: no episode has two frames, or ``image_key`` is not a camera of the dataset.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=root)
    if image_key not in meta.camera_keys:
        raise ValueError(f"{root} has no camera {image_key!r}; its cameras: {', '.join(meta.camera_keys)}")
    starts = np.asarray(meta.episodes["dataset_from_index"])
    lengths = np.asarray(meta.episodes["dataset_to_index"]) - starts
    usable = np.nonzero(lengths >= 2)[0]
    if image_key not in meta.video_keys:
        chunks, numbers = meta.episodes["data/chunk_index"], meta.episodes["data/file_index"]
        file = np.asarray([f"{c}/{n}" for c, n in zip(chunks, numbers, strict=True)])  # each episode's file
        files = np.unique(file[usable])
        keep = files[np.linspace(0, len(files) - 1, min(len(files), MAX_PARQUET_FILES)).round().astype(int)]
        usable = usable[np.isin(file[usable], keep)]
    if usable.size == 0:
        raise ValueError(f"{root}: no episode has two frames, so nothing can be seen to move")
    rng = np.random.default_rng(seed)
    order = np.concatenate([rng.permutation(usable) for _ in range(-(-pairs // usable.size))])[:pairs]
    first = np.sort(starts[order] + rng.integers(0, lengths[order] - 1))
    if image_key in meta.video_keys:
        a, b = _video_pairs(repo_id, root, image_key, first, meta.fps)
    else:
        needed = np.unique(np.concatenate([first, first + 1]))
        frames = _parquet_frames(root, image_key, needed)
        a, b = frames[np.searchsorted(needed, first)], frames[np.searchsorted(needed, first + 1)]
    return survey_frames(a, b, change_threshold)


def _as_unit(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames)
    return frames.astype(np.float32) / 255.0 if frames.dtype == np.uint8 else frames.astype(np.float32)


def _parquet_frames(root: str | Path, key: str, indices: np.ndarray) -> np.ndarray:
    """``(len(indices), H, W, 3)`` uint8: the frames of distinct global ``indices``, decoded from parquet."""
    import pyarrow.parquet as pq
    from PIL import Image

    wanted = {int(i): n for n, i in enumerate(indices)}
    out: list[np.ndarray | None] = [None] * len(indices)
    for file in sorted((Path(root) / "data").rglob("*.parquet")):
        index = pq.read_table(file, columns=["index"]).column("index").to_numpy()
        rows = [r for r, i in enumerate(index) if int(i) in wanted]
        if not rows:
            continue
        cells = pq.read_table(file, columns=[key]).column(key).take(rows).to_pylist()
        for r, cell in zip(rows, cells, strict=True):
            image = Image.open(io.BytesIO(cell["bytes"])) if cell.get("bytes") else Image.open(cell["path"])
            out[wanted[int(index[r])]] = np.asarray(image.convert("RGB"))
    missing = [int(i) for i, frame in zip(indices, out, strict=True) if frame is None]
    if missing:
        raise ValueError(f"{root}: frames {missing[:5]} are in no parquet file under data/")
    return np.stack(out)


def _video_pairs(
    repo_id: str, root: str | Path, key: str, first: np.ndarray, fps: float
) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``first`` and ``first + 1`` of a video camera, each ``(N, H, W, C)`` floats in [0, 1]."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dataset = LeRobotDataset(
        repo_id, root=root, video_backend="pyav", delta_timestamps={key: [0.0, 1.0 / fps]}
    )
    pairs = np.stack([dataset[int(i)][key].numpy() for i in first])  # (N, 2, C, H, W)
    pairs = pairs.transpose(0, 1, 3, 4, 2)
    return pairs[:, 0], pairs[:, 1]


__all__ = ["FrameSurvey", "survey_dataset", "survey_frames"]
