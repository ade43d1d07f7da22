"""Road's demonstrator and its datasets: on the road, under the speed cap, varied, and recorded as LeRobot data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from idbf_lr.data.demonstrators import RoadDemonstrator, RoadDemonstratorConfig, make_demonstrator
from idbf_lr.envs.road import RoadEnv


def test_demonstrations_stay_on_the_road_under_the_speed_cap_and_cover_speeds_and_offsets():
    demonstrator = make_demonstrator("road")
    assert isinstance(demonstrator, RoadDemonstrator)
    cfg, rng = demonstrator.config, np.random.default_rng(0)
    rollouts = [demonstrator.rollout(rng, 150) for _ in range(6)]
    assert all(r.safe for r in rollouts)
    geometry = demonstrator.env.geometry
    for r in rollouts:
        assert r.states.shape == (151, 2) and r.scenes.shape == (151, 5) and r.actions.shape == (150, 3)
        np.testing.assert_array_equal(r.states, r.scenes[:, 3:])  # what the car measures: speed, yaw rate
        assert (geometry.road_margin(r.scenes[:, 1], r.scenes[:, 2]) >= cfg.edge_margin).all()
        assert r.states[:, 0].max() <= cfg.speed_cap and r.states[:, 0].min() > 0
        assert (r.actions.min(0) >= [-1, 0, 0]).all() and (r.actions.max(0) <= [1, 1, 1]).all()
    speeds = np.concatenate([r.states[:, 0] for r in rollouts])
    offsets = np.concatenate([r.scenes[:, 1] for r in rollouts])
    actions = np.concatenate([r.actions for r in rollouts])
    assert speeds.max() - speeds.min() > 3.0 and offsets.max() - offsets.min() > 1.5
    assert (actions[:, 2] > 0.05).mean() > 0.02  # it brakes (for curves and slower cruise speeds)
    assert np.abs(np.diff(rollouts[0].scenes[:, 0])).max() < cfg.speed_cap * demonstrator.env.dt + 0.05


def test_the_demonstrator_slows_for_a_tight_curve_ahead():
    demonstrator = make_demonstrator("road")
    env = demonstrator.env
    env.reset(options={"state": [10.0, 0.0, 0.0, 7.0], "road_seed": 0})
    straight = demonstrator.action(0.0, 7.0)
    preview = env.road_observation()[3]
    assert abs(preview) < 0.05  # a road with no curve tighter than 20 m within 25 m of its start
    # The same state with a tight curve ahead: the aimed speed sqrt(2.5 / 0.08) = 5.6 m/s is below 7.
    env.road.kappa[env.road.index(20.0)] = 0.08
    braking = demonstrator.action(0.0, 7.0)
    assert braking[2] > straight[2] + 0.1 and braking[1] == 0.0


def test_a_demonstration_that_comes_too_close_to_the_edge_or_too_fast_is_rejected_where_it_did():
    rng = np.random.default_rng(0)
    close = RoadDemonstrator(RoadEnv(), RoadDemonstratorConfig(edge_margin=3.0)).rollout(rng, 50)
    assert not close.safe and len(close.actions) == 1 and len(close.states) == 2
    slow_cap = RoadDemonstratorConfig(
        min_speed=3.0, speed_mean=3.0, max_speed=3.0, speed_cap=3.0, accel_noise=3.0
    )
    fast = RoadDemonstrator(RoadEnv(), slow_cap).rollout(np.random.default_rng(1), 150)
    assert not fast.safe and fast.states[-1, 0] > 3.0 and (fast.states[:-1, 0] <= 3.0).all()
    with pytest.raises(ValueError, match="speed_cap"):
        RoadDemonstratorConfig(max_speed=9.0)


def test_collector_writes_a_tiny_road_dataset_of_camera_speed_and_yaw_rate(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from idbf_lr.data.collect import CollectionConfig, collect_dataset, env_of_dataset

    config = CollectionConfig(env="road", episodes=2, episode_length=5, seed=0, shard_size=1)
    root = collect_dataset(config, "local/tiny_road", tmp_path / "tiny_road")
    dataset = LeRobotDataset("local/tiny_road", root=root)
    assert dataset.num_episodes == 2 and dataset.num_frames == 10 and dataset.fps == 20
    features = dataset.meta.features
    assert tuple(features["observation.image"]["shape"]) == (96, 96, 3)
    assert tuple(features["observation.state"]["shape"]) == (2,)
    assert features["observation.state"]["names"] == ["speed", "yaw_rate"]
    assert tuple(features["action"]["shape"]) == (3,)
    assert features["action"]["names"] == ["steer", "throttle", "brake"]
    demonstrator = make_demonstrator("road")
    for episode in range(2):  # shard k = episode k: its rollout re-simulated from the shard's seed
        rollout = demonstrator.rollout(np.random.default_rng([0, episode]), 5)
        for t in (0, 4):
            frame = dataset[5 * episode + t]
            np.testing.assert_allclose(frame["observation.state"].numpy(), rollout.states[t], atol=1e-6)
            np.testing.assert_allclose(frame["action"].numpy(), rollout.actions[t], atol=1e-7)
            image = (frame["observation.image"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            np.testing.assert_array_equal(image, demonstrator.env.render_state(rollout.scene(t)))
    assert env_of_dataset(root) == "road"
    # Without the collection record, (2 states, 20 fps) is road's alone (push's is 10 fps).
    bare = tmp_path / "bare" / "meta"
    bare.mkdir(parents=True)
    (bare / "info.json").write_text((root / "meta" / "info.json").read_text())
    assert json.loads((bare / "info.json").read_text())["fps"] == 20
    assert env_of_dataset(bare.parent) == "road"
