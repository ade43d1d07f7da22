import json
import os
import subprocess
import sys

import numpy as np
import pytest

from idbf_lr.cli import main
from idbf_lr.data.collect import (
    CollectionConfig,
    CollectionError,
    collect_dataset,
    parts_dir,
)
from idbf_lr.data.demonstrators import make_demonstrator
from idbf_lr.data.summary import dataset_summary
from tests.conftest import TINY_EPISODES, TINY_LENGTH


def _load(repo_id, root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)


def _actions(dataset) -> np.ndarray:
    return np.stack([np.asarray(a) for a in dataset.hf_dataset["action"]])


def _expected_episodes(env: str, seed: int, shard_size: int, episodes: int, length: int):
    """Re-simulate what the collector should have kept: (states, actions) per episode, shard by shard."""
    demonstrator = make_demonstrator(env)
    kept = []
    for shard in range(-(-episodes // shard_size)):
        rng = np.random.default_rng([seed, shard])
        for _ in range(min(shard_size, episodes - shard * shard_size)):
            rollout = demonstrator.rollout(rng, length)
            while not rollout.safe:
                rollout = demonstrator.rollout(rng, length)
            kept.append(rollout)
    return demonstrator, kept


@pytest.mark.parametrize("env", ["nav", "driving"])
def test_round_trip_reloads_offline_with_the_same_actions_and_images(env, request):
    repo_id, root = request.getfixturevalue(f"tiny_{env}_dataset")
    assert os.environ["HF_HUB_OFFLINE"] == "1"
    dataset = _load(repo_id, root)
    assert dataset.num_episodes == TINY_EPISODES and dataset.num_frames == TINY_EPISODES * TINY_LENGTH
    assert dataset.fps == {"nav": 50, "driving": 20}[env]
    demonstrator, kept = _expected_episodes(env, 0, 2, TINY_EPISODES, TINY_LENGTH)
    for episode, rollout in enumerate(kept):
        for t in (0, TINY_LENGTH - 1):
            frame = dataset[episode * TINY_LENGTH + t]
            np.testing.assert_allclose(frame["action"].numpy(), rollout.actions[t], atol=1e-7)
            np.testing.assert_allclose(frame["observation.state"].numpy(), rollout.states[t], atol=1e-5)
            image = (frame["observation.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            np.testing.assert_array_equal(image, demonstrator.env.render_state(rollout.states[t]))
            assert frame["task"]


def test_kept_nav_episodes_never_collide(tiny_nav_dataset):
    from idbf_lr.envs.topdown_nav import NavGeometry

    dataset = _load(*tiny_nav_dataset)
    states = np.stack([np.asarray(s) for s in dataset.hf_dataset["observation.state"]])
    assert not NavGeometry().in_collision(states).any()


def test_kept_driving_episodes_keep_the_wall_margin(tiny_driving_dataset):
    from idbf_lr.data.demonstrators import DrivingDemonstratorConfig
    from idbf_lr.envs.ego_driving import EgoDrivingEnv

    dataset = _load(*tiny_driving_dataset)
    env = EgoDrivingEnv()
    states = [np.asarray(s, dtype=np.float64) for s in dataset.hf_dataset["observation.state"]]
    assert min(env.wall_distance(s) for s in states[1:]) >= DrivingDemonstratorConfig().wall_margin - 1e-3
    env.close()


def test_interrupted_collection_keeps_finished_episodes_and_resume_equals_an_uninterrupted_run(tmp_path):
    import idbf_lr.data.collect as collect_module

    config = CollectionConfig(env="nav", episodes=5, episode_length=10, seed=3, shard_size=3)
    reference = collect_dataset(config, "local/ref", tmp_path / "ref")

    saved = []
    original = collect_module.collect_shard

    def interrupt_after_four(config, repo_id, root, shard, progress=None):
        def counting(n):
            saved.append(n)
            if len(saved) == 4:
                raise KeyboardInterrupt

        return original(config, repo_id, root, shard, progress=counting)

    collect_module.collect_shard = interrupt_after_four
    try:
        with pytest.raises(KeyboardInterrupt):
            collect_dataset(config, "local/cut", tmp_path / "cut")
    finally:
        collect_module.collect_shard = original
    staging = parts_dir(tmp_path / "cut")
    assert (staging / "shard-00000" / "SHARD_DONE").exists()
    assert json.loads((staging / "shard-00001" / "SHARD_PARTIAL").read_text())["episodes"] == 1
    with pytest.raises(CollectionError, match="unfinished collection"):
        collect_dataset(config, "local/cut", tmp_path / "cut")

    resumed = collect_dataset(config, "local/cut", tmp_path / "cut", resume=True)
    np.testing.assert_array_equal(
        _actions(_load("local/cut", resumed)), _actions(_load("local/ref", reference))
    )
    assert not staging.exists()


def test_resume_extends_a_finished_dataset_to_more_episodes(tmp_path):
    small = CollectionConfig(env="nav", episodes=4, episode_length=10, seed=1, shard_size=2)
    root = collect_dataset(small, "local/grow", tmp_path / "grow")
    bigger = CollectionConfig(env="nav", episodes=6, episode_length=10, seed=1, shard_size=2)
    collect_dataset(bigger, "local/grow", root, resume=True)
    direct = collect_dataset(bigger, "local/direct", tmp_path / "direct")
    grown = _load("local/grow", root)
    assert grown.num_episodes == 6
    np.testing.assert_array_equal(_actions(grown), _actions(_load("local/direct", direct)))
    summary = dataset_summary(root)
    assert summary["collection"]["episodes"] == 6 and summary["env"] == "nav"
    assert summary["episodes"] == 6 and summary["features"]["action"]["shape"] == [2]


def test_two_workers_give_the_same_dataset_as_one(tmp_path):
    config = CollectionConfig(env="driving", episodes=4, episode_length=10, seed=5, shard_size=2)
    one = collect_dataset(config, "local/w1", tmp_path / "w1", workers=1)
    two = collect_dataset(config, "local/w2", tmp_path / "w2", workers=2)
    np.testing.assert_array_equal(_actions(_load("local/w1", one)), _actions(_load("local/w2", two)))


def _cli_error(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    message = capsys.readouterr().err.strip()
    assert len(message.splitlines()) == 1
    return message


def test_unknown_env_is_a_one_line_error(capsys, tmp_path):
    message = _cli_error(
        capsys, ["collect", "--env", "mars", "--episodes", "1", "--root", str(tmp_path / "x")]
    )
    assert "unknown env 'mars'" in message and not (tmp_path / "x").exists()


@pytest.mark.parametrize("episodes", ["0", "-3"])
def test_non_positive_episode_count_is_a_one_line_error(capsys, tmp_path, episodes):
    message = _cli_error(
        capsys, ["collect", "--env", "nav", "--episodes", episodes, "--root", str(tmp_path / "x")]
    )
    assert "--episodes must be a positive integer" in message


def test_existing_root_without_resume_is_refused_and_left_intact(capsys, tiny_nav_dataset):
    repo_id, root = tiny_nav_dataset
    before = sorted(p.name for p in root.rglob("*"))
    message = _cli_error(capsys, ["collect", "--env", "nav", "--episodes", "9", "--root", str(root)])
    assert "already exists: pass --resume" in message
    assert sorted(p.name for p in root.rglob("*")) == before


def test_resume_on_a_folder_that_is_not_a_dataset_is_refused(capsys, tmp_path):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("keep me")
    message = _cli_error(
        capsys, ["collect", "--env", "nav", "--episodes", "2", "--root", str(tmp_path / "junk"), "--resume"]
    )
    assert "is not a LeRobotDataset" in message
    assert (tmp_path / "junk" / "notes.txt").read_text() == "keep me"


def test_resume_with_another_env_names_the_mismatch(capsys, tiny_nav_dataset):
    _, root = tiny_nav_dataset
    message = _cli_error(
        capsys, ["collect", "--env", "driving", "--episodes", "9", "--root", str(root), "--resume"]
    )
    assert "observation.state" in message and "driving" in message


def test_resume_with_other_settings_names_the_mismatch(capsys, tiny_nav_dataset):
    _, root = tiny_nav_dataset
    message = _cli_error(
        capsys,
        [
            "collect",
            "--env",
            "nav",
            "--episodes",
            "9",
            "--episode-length",
            "50",
            "--root",
            str(root),
            "--resume",
        ],
    )
    assert "episode_length: 20 there, 50 asked" in message


def test_resume_with_videos_on_an_image_dataset_names_the_feature(capsys, tiny_nav_dataset):
    _, root = tiny_nav_dataset
    message = _cli_error(
        capsys, ["collect", "--env", "nav", "--episodes", "9", "--root", str(root), "--resume", "--videos"]
    )
    assert "observation.image" in message and "video" in message


def test_info_prints_episodes_frames_features_and_fps(capsys, tiny_driving_dataset):
    _, root = tiny_driving_dataset
    main(["info", "--root", str(root)])
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == TINY_EPISODES and summary["frames"] == TINY_EPISODES * TINY_LENGTH
    assert summary["fps"] == 20
    assert summary["features"]["observation.image"]["shape"] == [64, 64, 3]
    assert summary["features"]["observation.state"]["shape"] == [4]


def test_video_datasets_round_trip_with_the_pyav_backend(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    config = CollectionConfig(env="nav", episodes=2, episode_length=10, seed=0, videos=True, shard_size=1)
    root = collect_dataset(config, "local/vid", tmp_path / "vid")
    dataset = LeRobotDataset("local/vid", root=root, video_backend="pyav")
    demonstrator, kept = _expected_episodes("nav", 0, 1, 2, 10)
    frame = dataset[13]
    image = frame["observation.image"].permute(1, 2, 0).numpy() * 255
    expected = demonstrator.env.render_state(kept[1].states[3]).astype(np.float64)
    assert np.abs(image - expected).mean() < 6.0  # lossy AV1, but the same picture


def test_lerobot_dataset_viz_writes_an_rrd(tiny_nav_dataset, tmp_path):
    repo_id, root = tiny_nav_dataset
    command = [
        sys.executable,
        "-m",
        "lerobot.scripts.lerobot_dataset_viz",
        "--repo-id",
        repo_id,
        "--root",
        str(root),
        "--episode-index",
        "0",
        "--save",
        "1",
        "--output-dir",
        str(tmp_path),
    ]
    subprocess.run(
        command, check=True, capture_output=True, env={**os.environ, "HF_HUB_OFFLINE": "1"}, timeout=300
    )
    assert list(tmp_path.glob("*.rrd"))


def test_demonstrator_options_change_the_actions_and_are_recorded(tmp_path):
    root = tmp_path / "noisy"
    main(
        ["collect", "--env", "driving", "--episodes", "2", "--episode-length", "20", "--root", str(root),
         "--repo-id", "local/noisy", "--demonstrator-option", "steering_noise=0.4"]
    )  # fmt: skip
    recorded = json.loads((root / "meta" / "idbf_collection.json").read_text())
    assert recorded["demonstrator"] == {"steering_noise": 0.4}
    noisy = _actions(_load("local/noisy", root))
    plain_root = tmp_path / "plain"
    main(["collect", "--env", "driving", "--episodes", "2", "--episode-length", "20", "--root", str(plain_root),
          "--repo-id", "local/plain"])  # fmt: skip
    plain = _actions(_load("local/plain", plain_root))
    # White steering noise of std 0.4 instead of 0.08: the step-to-step steering changes grow.
    assert np.diff(noisy[:, 1]).std() > 2 * np.diff(plain[:, 1]).std()


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ("wobble=1", "unknown demonstrator option 'wobble' for driving"),
        ("steering_noise", "takes name=value"),
        ("rest_start_fraction=1.5", "rest_start_fraction must be in [0, 1]"),
    ],
)
def test_a_bad_demonstrator_option_is_refused_before_anything_is_written(capsys, tmp_path, option, message):
    error = _cli_error(
        capsys,
        ["collect", "--env", "driving", "--episodes", "1", "--root", str(tmp_path / "d"),
         "--demonstrator-option", option],
    )  # fmt: skip
    assert message in error and list(tmp_path.iterdir()) == []


def test_rest_starts_begin_at_standstill_accelerate_and_leave_other_rollouts_unchanged():
    """rest_start_fraction 1: every driving rollout starts at 0 m/s and speeds up; the default (0) draws no
    extra random numbers, so its rollouts are the ones collected before the option existed."""
    rest = make_demonstrator("driving", {"rest_start_fraction": 1.0})
    rollout = rest.rollout(np.random.default_rng(3), 30)
    speeds = rollout.states[:, 3]
    assert speeds[0] == 0.0 and speeds[-1] > 1.0 and np.all(np.diff(speeds[:10]) > 0)
    default, explicit_zero = (
        make_demonstrator("driving"),
        make_demonstrator("driving", {"rest_start_fraction": 0.0}),
    )
    a = default.rollout(np.random.default_rng(3), 10)
    b = explicit_zero.rollout(np.random.default_rng(3), 10)
    assert a.states[0, 3] > 1.0
    np.testing.assert_array_equal(a.actions, b.actions)
