"""SafetyFilteredPolicy: a real PreTrainedPolicy around plain callables and a LeRobot ACT policy."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from analytic_models import DiscBarrierModel, disc_projection, position_image
from lerobot.policies.pretrained import PreTrainedPolicy

from idbf_lr.certificate.lie import ClassK
from idbf_lr.filters.baselines import BCDensityFilter, SamplingConfig
from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy
from idbf_lr.filters.outcome import FilterStatus
from idbf_lr.filters.processor_safety_filtered import identity_processors


class ConstantPolicy:
    """A plain callable base policy that counts its resets."""

    def __init__(self, action: torch.Tensor) -> None:
        self.action = action
        self.resets = 0

    def __call__(self, batch):
        return self.action.expand(batch["observation.image"].shape[0], -1).clone()

    def reset(self) -> None:
        self.resets += 1


def config(**kwargs) -> SafetyFilteredConfig:
    return SafetyFilteredConfig(action_low=[-1.0, -1.0], action_high=[1.0, 1.0], **kwargs)


def test_wrapper_is_a_pretrained_policy_that_filters_a_plain_callable():
    base = ConstantPolicy(torch.tensor([1.0, 0.0]))
    policy = SafetyFilteredPolicy.from_barrier_model(base, DiscBarrierModel(), config())
    assert isinstance(policy, PreTrainedPolicy) and policy.config.type == "safety_filtered"
    positions = torch.tensor([[0.0, 0.0], [0.9, 0.0], [0.95, 0.2]])
    x = 4.0 * position_image(positions)[:, 0, 0, :2] - 2.0
    action = policy.select_action({"observation.image": position_image(positions)})
    expected = disc_projection(x.double(), torch.tensor([[1.0, 0.0]] * 3, dtype=torch.float64)).float()
    torch.testing.assert_close(action, expected, atol=1e-6, rtol=0)
    diag = policy.last_diagnostics
    assert diag.status.tolist() == [FilterStatus.UNCHANGED, FilterStatus.PROJECTED, FilterStatus.PROJECTED]
    assert bool((diag.residual_after > -1e-7).all())
    assert set(diag.to_dict()) >= {
        "barrier",
        "residual_before",
        "residual_after",
        "intervention",
        "status",
        "relaxed",
    }


def two_env_policy():
    """A constant base policy filtered with the disc barrier, and an observation of two envs."""
    base = ConstantPolicy(torch.tensor([0.0, 0.5]))
    model = DiscBarrierModel()
    policy = SafetyFilteredPolicy.from_barrier_model(base, model, config())
    return base, model, policy, {"observation.image": position_image([[0.2, 0.2], [0.3, 0.3]])}


def test_reset_resets_the_base_policy_and_the_latent_state():
    base, model, policy, obs = two_env_policy()
    policy.select_action(obs)
    policy.select_action(obs)
    torch.testing.assert_close(model.calls[-1][1], torch.tensor([[0.0, 0.5], [0.0, 0.5]]))
    policy.reset()
    policy.select_action(obs)
    assert base.resets == 1
    assert torch.equal(model.calls[-1][0], torch.zeros(2, 2))


def test_reset_of_some_envs_clears_only_their_latent_state():
    base, model, policy, obs = two_env_policy()
    policy.select_action(obs)
    policy.reset(env_ids=[1])
    policy.select_action(obs)
    x_prev, u_prev = model.calls[-1][0], model.calls[-1][1]
    assert base.resets == 0
    assert torch.equal(x_prev[1], torch.zeros(2)) and torch.equal(u_prev[1], torch.zeros(2))
    assert not torch.equal(x_prev[0], torch.zeros(2))
    torch.testing.assert_close(u_prev[0], torch.tensor([0.0, 0.5]))


def test_config_overrides_of_the_class_k_function_reach_the_filter():
    model = DiscBarrierModel(alpha=3.0)
    policy = SafetyFilteredPolicy.from_barrier_model(ConstantPolicy(torch.zeros(2)), model, config(b0=0.2))
    assert policy.action_filter.class_k == ClassK(alpha=3.0, b0=0.2)  # the model's alpha, the config's b0
    policy = SafetyFilteredPolicy.from_barrier_model(ConstantPolicy(torch.zeros(2)), model, config(alpha=0.5))
    assert policy.action_filter.class_k == ClassK(alpha=0.5, b0=0.0)  # a model without a margin: 0
    model.filter_margin = 0.3  # a checkpoint that ships its run-time margin
    policy = SafetyFilteredPolicy.from_barrier_model(ConstantPolicy(torch.zeros(2)), model, config())
    assert policy.action_filter.class_k == ClassK(alpha=3.0, b0=0.3)
    policy = SafetyFilteredPolicy.from_barrier_model(ConstantPolicy(torch.zeros(2)), model, config(b0=0.0))
    assert policy.action_filter.class_k == ClassK(alpha=3.0, b0=0.0)  # the config still overrides it


def test_lerobot_style_loop_under_inference_mode_with_identity_processors():
    policy = SafetyFilteredPolicy.from_barrier_model(
        ConstantPolicy(torch.tensor([1.0, 1.0])), DiscBarrierModel(), config()
    )
    pre, post = identity_processors()
    policy.reset()
    position = torch.tensor([[0.5, 0.5]])
    for _ in range(30):  # integrate the single integrator for a few steps: the filter keeps B >= 0
        with torch.inference_mode():
            action = post(policy.select_action(pre({"observation.image": position_image(position)})))
        position = position + 0.05 * action
    assert (position**2).sum().item() <= 1.0 + 1e-3
    assert policy.last_diagnostics.status.item() == FilterStatus.PROJECTED


def tiny_act(action_mean: tuple[float, float] = (0.0, 0.0)):
    """A randomly initialised LeRobot ACT policy (no pretrained backbone) and its processors."""
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from tests.tiny_models import tiny_act_config

    act_config = tiny_act_config()
    torch.manual_seed(0)
    act = ACTPolicy(act_config).eval()
    stats = {
        "observation.image": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.2)},
        "observation.state": {"mean": torch.zeros(2), "std": torch.ones(2)},
        "action": {"mean": torch.tensor(action_mean), "std": torch.ones(2)},
    }
    pre, post = make_pre_post_processors(act_config, dataset_stats=stats)
    return act, pre, post


def test_wraps_a_lerobot_act_policy_with_its_processors():
    act, pre, post = tiny_act()
    reference = copy.deepcopy(act)
    wide = SafetyFilteredConfig(action_low=[-100.0, -100.0], action_high=[100.0, 100.0])
    policy = SafetyFilteredPolicy.from_barrier_model(act, DiscBarrierModel(), wide, pre, post)
    batch = {
        "observation.image": position_image([[0.0, 0.0], [0.1, 0.0]]),
        "observation.state": torch.zeros(2, 2),
    }
    policy.reset()
    reference.reset()
    with torch.inference_mode():
        action = policy.select_action(dict(batch))
        expected = post(reference.select_action(pre(dict(batch))))
    torch.testing.assert_close(action, expected)  # deep inside the disc: nothing to filter
    assert policy.last_diagnostics.status.tolist() == [FilterStatus.UNCHANGED] * 2
    assert any(p is next(act.parameters()) for p in policy.parameters())  # base registered as a submodule


def test_sampling_baseline_plugs_into_the_same_wrapper():
    def density(batch, candidates):
        return (candidates[..., 0] <= 0.0).to(candidates.dtype)

    flt = BCDensityFilter(density, [-1, -1], [1, 1], SamplingConfig(threshold=0.5, seed=1))
    policy = SafetyFilteredPolicy(config(), ConstantPolicy(torch.tensor([0.5, 0.5])), flt)
    action = policy.select_action({"observation.image": position_image([[0.0, 0.0]] * 4)})
    assert bool((action[:, 0] <= 0.0).all())
    assert policy.last_diagnostics.status.tolist() == [FilterStatus.SAMPLED] * 4


def test_training_entry_points_fail_with_clear_errors_and_the_box_defaults_to_the_checkpoints():
    policy = SafetyFilteredPolicy.from_barrier_model(
        ConstantPolicy(torch.zeros(2)), DiscBarrierModel(), config()
    )
    with pytest.raises(NotImplementedError, match="not trained"):
        policy.forward({})
    model = DiscBarrierModel()
    model.action_box = ([-0.5, -2.0], [0.5, 2.0])  # the box the barrier was trained in
    boxed = SafetyFilteredPolicy.from_barrier_model(
        ConstantPolicy(torch.zeros(2)), model, SafetyFilteredConfig()
    )
    np.testing.assert_array_equal(boxed.action_filter.qp.low, [-0.5, -2.0])
    np.testing.assert_array_equal(boxed.action_filter.qp.high, [0.5, 2.0])
    with pytest.raises(ValueError, match="action_low and action_high"):
        SafetyFilteredPolicy.from_barrier_model(
            ConstantPolicy(torch.zeros(2)), model, SafetyFilteredConfig(action_low=[-1.0, -1.0])
        )
    with pytest.raises(ValueError, match="action_low < action_high"):
        SafetyFilteredConfig(action_low=[1.0], action_high=[-1.0])


class DiscEnv(gym.Env):
    """Single integrator ``p <- p + 0.1 u`` whose ``pixels`` encode ``p`` like ``position_image``."""

    metadata = {"render_modes": []}
    task = task_description = "stay in the unit disc"
    _max_episode_steps = 40  # read by lerobot's rollout

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Dict(
            {
                "pixels": gym.spaces.Box(0, 255, (8, 8, 3), dtype=np.uint8),
                "agent_pos": gym.spaces.Box(-2.0, 2.0, (2,), dtype=np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.position = np.zeros(2)

    def _obs(self) -> dict[str, np.ndarray]:
        image = position_image(torch.as_tensor(self.position))[0].permute(1, 2, 0).numpy()
        return {
            "pixels": np.round(image * 255).astype(np.uint8),
            "agent_pos": self.position.astype(np.float32),
        }

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.position = np.array([0.5, 0.0]) + self.np_random.uniform(-0.2, 0.2, 2)
        return self._obs(), {}

    def step(self, action):
        self.position = self.position + 0.1 * np.asarray(action, dtype=np.float64)
        return self._obs(), 0.0, False, False, {}


def test_runs_inside_lerobot_rollout_and_keeps_the_state_safe():
    from lerobot.scripts.lerobot_eval import rollout

    env = gym.vector.SyncVectorEnv([DiscEnv, DiscEnv])
    policy = SafetyFilteredPolicy.from_barrier_model(
        ConstantPolicy(torch.tensor([1.0, 0.3])), DiscBarrierModel(), config()
    )
    pre, post = identity_processors()
    env_pre, env_post = identity_processors()[0], identity_processors()[0]
    out = rollout(env, policy, env_pre, env_post, pre, post, seeds=[0, 1], return_observations=True)
    positions = out["observation"]["observation.state"]  # (2, 41, 2)
    assert positions.shape[1] == 41
    assert (positions**2).sum(-1).max().item() <= 1.0 + 0.05  # 8-bit pixels quantise the latent
    assert (positions**2).sum(-1)[:, -1].min().item() >= 0.9  # pushed against the boundary, not stuck
    env.close()


def test_act_policy_runs_through_lerobot_rollout_and_the_filter_keeps_it_in_the_disc():
    from lerobot.scripts.lerobot_eval import rollout

    act, act_pre, act_post = tiny_act(action_mean=(3.0, 0.0))  # u_ref pushes +x, out of the disc
    policy = SafetyFilteredPolicy.from_barrier_model(act, DiscBarrierModel(), config(), act_pre, act_post)
    env = gym.vector.SyncVectorEnv([DiscEnv, DiscEnv])
    pre, post = identity_processors()
    env_pre, env_post = identity_processors()[0], identity_processors()[0]
    margins = []  # a^T u_ref - b per env and step: < 0 where u_ref alone would break the barrier condition
    original = policy.select_action

    def recording_select_action(batch):
        action = original(batch)
        margins.extend(policy.last_diagnostics.residual_before.tolist())
        return action

    policy.select_action = recording_select_action
    out = rollout(env, policy, env_pre, env_post, pre, post, seeds=[0, 1], return_observations=True)
    positions = out["observation"]["observation.state"]  # (2, 41, 2)
    assert positions.shape[1] == 41
    assert (positions**2).sum(-1).max().item() <= 1.0 + 0.05  # 8-bit pixels quantise the latent
    assert positions[:, -1, 0].min().item() > 0.8  # driven to the boundary by ACT, held there by the filter
    assert len(margins) == 2 * 40 and min(margins) < 0.0  # the filter had ACT's actions to correct
    env.close()


# --------------------------------------------------------------------------- the live view (Rerun)
def rollout(policy: SafetyFilteredPolicy, steps: int = 12) -> list[torch.Tensor]:
    """Drive the disc's single integrator toward the rim; the applied actions."""
    position, actions = torch.tensor([[0.0, 0.0]]), []
    policy.reset()
    for _ in range(steps):
        actions.append(policy.select_action({"observation.image": position_image(position)}))
        position = position + 0.1 * actions[-1]
    return actions


def rrd_series(path, entity: str) -> list[float]:
    import rerun.dataframe as rdf

    table = rdf.load_recording(str(path)).view(index="log_tick", contents=entity).select().read_all()
    column = next(name for name in table.column_names if name.startswith(entity + ":Scalars"))
    return [row[0] for row in table.column(column).to_pylist() if row is not None]


def rrd_entities(path) -> set[str]:
    import rerun.dataframe as rdf

    return {column.entity_path for column in rdf.load_recording(str(path)).schema().component_columns()}


def test_logs_every_step_into_the_loops_active_recording_without_changing_the_actions(tmp_path):
    import rerun as rr

    base = ConstantPolicy(torch.tensor([1.0, 0.2]))
    quiet = rollout(SafetyFilteredPolicy.from_barrier_model(base, DiscBarrierModel(), config(b0=0.1)))
    policy = SafetyFilteredPolicy.from_barrier_model(base, DiscBarrierModel(), config(b0=0.1))
    stream = rr.RecordingStream("loop_under_test")  # what lerobot-record's init_rerun makes
    stream.save(str(tmp_path / "loop.rrd"))
    with stream:  # the active recording of this thread
        actions = rollout(policy)
        stream.log("action.vx", rr.Scalars(0.0))  # LeRobot's own rows beside the filter's
    stream.flush()
    for logged, plain in zip(actions, quiet, strict=True):
        assert torch.equal(logged, plain)  # logging reads the diagnostics, it never changes u
    entities = rrd_entities(tmp_path / "loop.rrd")
    expected = {
        "/safety_filter/barrier/B",
        "/safety_filter/barrier/b0",
        "/safety_filter/action/u_ref/u0",
        "/safety_filter/action/u/u1",
        "/safety_filter/filter/intervention",
        "/safety_filter/status/UNCHANGED",
        "/safety_filter/status/PROJECTED",
        "/safety_filter/events",
        "/action.vx",
    }
    assert expected <= entities, sorted(entities)
    u0 = rrd_series(tmp_path / "loop.rrd", "/safety_filter/action/u/u0")
    np.testing.assert_allclose(u0, [float(a[0, 0]) for a in actions])
    assert rrd_series(tmp_path / "loop.rrd", "/safety_filter/barrier/b0") == [0.1] * len(actions)
    unchanged = rrd_series(tmp_path / "loop.rrd", "/safety_filter/status/UNCHANGED")
    projected = rrd_series(tmp_path / "loop.rrd", "/safety_filter/status/PROJECTED")
    assert unchanged and projected and len(unchanged) + len(projected) == len(actions)  # one point a step
    assert set(unchanged) == {0.0} and set(projected) == {2.0}  # each status on its own row


def test_without_a_recording_or_when_off_nothing_is_logged(monkeypatch):
    import rerun as rr

    assert rr.get_data_recording() is None
    policy = SafetyFilteredPolicy.from_barrier_model(
        ConstantPolicy(torch.ones(2)), DiscBarrierModel(), config()
    )
    rollout(policy, steps=3)
    assert policy.live_view.stream is None
    off = config()
    off.rerun.mode = "off"
    policy = SafetyFilteredPolicy.from_barrier_model(ConstantPolicy(torch.ones(2)), DiscBarrierModel(), off)
    assert policy.live_view is None

    def no_rerun_please():
        raise AssertionError("mode off looked for a recording")

    monkeypatch.setattr(rr, "get_data_recording", no_rerun_please)
    stream = rr.RecordingStream("an_active_one")
    stream.memory_recording()
    with stream:
        rollout(policy, steps=3)


def test_its_own_recording_for_loops_that_make_none(tmp_path):
    from idbf_lr.filters.live_view import RerunViewConfig

    own = config(rerun=RerunViewConfig(mode="save", path=str(tmp_path / "filter.rrd")))
    policy = SafetyFilteredPolicy.from_barrier_model(ConstantPolicy(torch.ones(2)), DiscBarrierModel(), own)
    rollout(policy, steps=5)
    rollout(policy, steps=4)
    policy.live_view.close()
    entities = rrd_entities(tmp_path / "filter.rrd")
    assert {"/safety_filter/camera", "/safety_filter/barrier/B", "/safety_filter/events"} <= entities
    assert len(rrd_series(tmp_path / "filter.rrd", "/safety_filter/barrier/B")) == 9
    with pytest.raises(ValueError, match="needs a path"):
        RerunViewConfig(mode="save")
    with pytest.raises(ValueError, match="mode must be one of"):
        RerunViewConfig(mode="viewer")


# --------------------------------------------------------------------------- a LeRobot robot's features
def robot_features(cameras: dict[str, tuple[int, int, int]], actions: int = 2) -> dict[str, dict]:
    """What ``lerobot-record`` makes of a robot: ``observation.images.<cam>`` (H, W, C), state, action."""
    features = {
        f"observation.images.{name}": {
            "dtype": "video",
            "shape": shape,
            "names": ["height", "width", "channels"],
        }
        for name, shape in cameras.items()
    }
    features["observation.state"] = {"dtype": "float32", "shape": (2,), "names": ["x", "y"]}
    features["action"] = {
        "dtype": "float32",
        "shape": (actions,),
        "names": [f"joint_{i}" for i in range(actions)],
    }
    return features


def trained_config(**kwargs) -> SafetyFilteredConfig:
    from lerobot.configs.types import FeatureType, PolicyFeature

    filtered = config(**kwargs)
    filtered.input_features = {
        "observation.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 64, 64)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(2,)),
    }
    return filtered


def test_a_robots_single_camera_feeds_the_filter_and_mismatches_are_one_line_errors():
    from idbf_lr.filters.modeling_safety_filtered import check_robot_actions, match_robot_features

    filtered = trained_config()
    keys = match_robot_features(filtered, robot_features({"top": (64, 64, 3)}))
    assert filtered.image_key == "observation.images.top"
    assert "observation.images.top" in filtered.input_features  # what LeRobot's feature check compares
    assert keys.cameras == ("top",) and keys.action_names == ("joint_0", "joint_1")
    two = robot_features({"front": (64, 64, 3), "wrist": (64, 64, 3)})
    errors = {
        "two cameras": (trained_config(), two),
        "a missing one": (trained_config(image_key="observation.images.top"), two),
        "no camera": (trained_config(), robot_features({})),
        "a wrong size": (trained_config(), robot_features({"front": (480, 640, 3)})),
    }
    messages = {}
    for what, (filtered, features) in errors.items():
        with pytest.raises(ValueError) as error:
            match_robot_features(filtered, features)
        messages[what] = str(error.value)
        assert "\n" not in messages[what], what
    assert "robot presents observation.images.front, observation.images.wrist" in messages["two cameras"]
    assert "--policy.image_key=observation.images.front" in messages["a missing one"]
    assert "no camera" in messages["no camera"]
    assert "gives 480x640x3 frames, the barrier was trained on 64x64x3" in messages["a wrong size"]
    check_robot_actions(robot_features({}), 2)
    with pytest.raises(ValueError, match=r"^the robot takes 6-dim actions \(joint_0, .*box has 2 dims"):
        check_robot_actions(robot_features({}, actions=6), 2)


def test_a_path_sends_the_loops_recording_to_a_file(tmp_path):
    import rerun as rr

    from idbf_lr.filters.live_view import RerunViewConfig

    stream = rr.RecordingStream("headless_loop")  # a loop's recording whose viewer could not start
    stream.memory_recording()
    with stream:
        redirected = config(rerun=RerunViewConfig(path=str(tmp_path / "loop.rrd")))
        policy = SafetyFilteredPolicy.from_barrier_model(
            ConstantPolicy(torch.ones(2)), DiscBarrierModel(), redirected
        )
        rollout(policy, steps=4)
        rollout(policy, steps=3)  # a second episode: the same file, not a new one
        stream.log("observation.x", rr.Scalars(1.0))  # the loop's own rows go there too
    stream.flush()
    assert {"/safety_filter/barrier/B", "/observation.x"} <= rrd_entities(tmp_path / "loop.rrd")
    assert len(rrd_series(tmp_path / "loop.rrd", "/safety_filter/barrier/B")) == 7
