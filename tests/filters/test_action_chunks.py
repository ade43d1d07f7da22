"""Whole action chunks (``SafetyFilteredPolicy.predict_action_chunk``, ``idbf_lr.filters.chunks``) and chunked
base policies through ``select_action``: ACT's action queue, Diffusion's observation history."""

from __future__ import annotations

import copy

import pytest
import torch
from analytic_models import DiscBarrierModel, disc_projection, position_image

from idbf_lr.filters.barrier_filter import make_idbf_filter
from idbf_lr.filters.baselines import BCDensityFilter, SamplingConfig
from idbf_lr.filters.chunks import imagine_step
from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy
from idbf_lr.filters.outcome import FilterStatus, OutOfDistributionConfig

DT = 0.1


class DiscWorldModel(DiscBarrierModel):
    """The disc model with its exact world-model step: ``f = 0``, ``g = I``, so ``x' = x + dt u``."""

    dt = DT

    def predict(self, x0: torch.Tensor, u_seq: torch.Tensor) -> torch.Tensor:
        """``x0 (N, d)``, ``u_seq (N, T, m)`` -> ``(N, T + 1, d)`` under zero-order hold."""
        steps = x0[:, None, :] + DT * torch.cumsum(u_seq.to(x0.dtype), dim=1)
        return torch.cat([x0[:, None, :], steps], dim=1)


class FlatWorldModel(DiscWorldModel):
    """B = 2 everywhere and independent of x: the barrier condition always holds."""

    def barrier(self, x: torch.Tensor) -> torch.Tensor:
        return torch.full(x.shape[:1], 2.0, dtype=x.dtype)


class ChunkPolicy:
    """A chunked base policy: the same ``(T, m)`` chunk for every env, its first action from select_action."""

    def __init__(self, chunk: torch.Tensor) -> None:
        self.chunk = chunk
        self.resets = 0

    def predict_action_chunk(self, batch):
        return self.chunk.expand(batch["observation.image"].shape[0], -1, -1).clone()

    def select_action(self, batch):
        return self.predict_action_chunk(batch)[:, 0]

    def reset(self) -> None:
        self.resets += 1


def config(**kwargs) -> SafetyFilteredConfig:
    return SafetyFilteredConfig(action_low=[-1.0, -1.0], action_high=[1.0, 1.0], **kwargs)


def disc_observation(positions) -> dict[str, torch.Tensor]:
    positions = torch.as_tensor(positions, dtype=torch.float32)
    return {"observation.image": position_image(positions), "observation.state": positions.clone()}


def latent_of(positions) -> torch.Tensor:
    """The disc model's latent of ``position_image(positions)`` (the 8-bit-free float round trip)."""
    return 4.0 * position_image(torch.as_tensor(positions, dtype=torch.float32))[:, 0, 0, :2] - 2.0


OUTWARD = torch.tensor([[1.0, 0.0]] * 6)  # a chunk heading straight off the disc from x = (0.5, 0)


def test_a_chunk_is_each_action_projected_at_its_imagined_latent_in_order():
    model = DiscWorldModel()
    policy = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(OUTWARD), model, config())
    start = [[0.5, 0.0], [-0.5, 0.0]]
    chunk = policy.predict_action_chunk(disc_observation(start))
    assert chunk.shape == (2, 6, 2)
    # Independently: the exact projection of the disc, the latent advanced by the *filtered* action.
    x = latent_of(start).double()
    for t in range(6):
        u_ref = OUTWARD[t].double().expand(2, 2)
        expected = disc_projection(x, u_ref).clamp(-1.0, 1.0)
        torch.testing.assert_close(chunk[:, t].double(), expected, atol=1e-6, rtol=0)
        x = x + DT * expected
    diagnostics = policy.last_chunk_diagnostics
    assert diagnostics.status[0].tolist() == [FilterStatus.PROJECTED] * 6  # heading out: every action moved
    assert diagnostics.status[1].tolist() == [FilterStatus.UNCHANGED] * 6  # inward from (-0.5, 0): none
    torch.testing.assert_close(diagnostics.u, chunk)
    torch.testing.assert_close(diagnostics.u_ref, OUTWARD.expand(2, -1, -1))
    expected_b = 1.0 - (diagnostics.latents.double() ** 2).sum(-1)
    torch.testing.assert_close(diagnostics.barrier, expected_b, atol=1e-6, rtol=0)
    assert bool((diagnostics.barrier > 0).all())  # the filtered imagination stays on the disc
    # the imagined latents are the world model's rollout under the applied chunk
    rollout = model.predict(diagnostics.latents[:, 0], chunk[:, :-1])
    torch.testing.assert_close(diagnostics.latents, rollout, atol=1e-6, rtol=0)


@pytest.mark.parametrize("trace", [False, True], ids=["eager", "traced"])
def test_the_chunk_equals_filter_then_filter_latents_along_the_world_models_rollout(
    tiny_idbf_checkpoint, trace
):
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy

    model = IDBFPolicy.from_pretrained(tiny_idbf_checkpoint).eval()
    generator = torch.Generator().manual_seed(3)
    reference = torch.rand(1, 5, 2, generator=generator) * 2.4 - 1.2  # some of it outside the box
    observation = {
        "observation.image": torch.rand(3, 3, 64, 64, generator=generator),
        "observation.state": torch.zeros(3, 2),
    }
    # b0 about the random barrier's value: the constraint binds. trace: the world model's step as a frozen graph
    settings = SafetyFilteredConfig(b0=0.2976, trace=trace)
    policy = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(reference[0]), model, settings)
    policy.select_action(observation)  # one step of history, so the latent is a recursion's
    with torch.inference_mode():  # as LeRobot's loops call it
        chunk = policy.predict_action_chunk(observation)

    twin = make_idbf_filter(model, settings)  # the same filter, computed step by step here
    twin.filter(observation, reference[0, :1].expand(3, 2))
    u, first = twin.filter(observation, reference[0, :1].expand(3, 2).clone())
    x, expected, statuses = twin.latent.x_prev.clone(), [u], [first.status.numpy()]
    for t in range(1, 5):
        x = model.predict(x, expected[-1][:, None, :])[:, -1]
        u, _, status = twin.filter_latents(x, reference[0, t].expand(3, 2).clone(), expected[-1])
        expected.append(u)
        statuses.append(status)
    assert policy.world_model_step.traced == trace  # rk4: a fixed-step integrator, traced when asked
    torch.testing.assert_close(chunk, torch.stack(expected, dim=1), atol=0, rtol=0)  # the same numbers
    status = policy.last_chunk_diagnostics.status
    assert status.T.tolist() == [s.tolist() for s in statuses]
    assert FilterStatus.PROJECTED in status.flatten().tolist()  # the barrier acted on imagined latents
    # the tracker holds what select_action would have committed for this observation, nothing imagined
    tracker, twin_tracker = policy.action_filter.latent, twin.latent
    torch.testing.assert_close(tracker.x_prev, twin_tracker.x_prev, atol=0, rtol=0)
    torch.testing.assert_close(tracker.u_prev, twin_tracker.u_prev, atol=0, rtol=0)
    assert tracker.steps.tolist() == twin_tracker.steps.tolist() == [2, 2, 2]


def test_a_barrier_that_always_holds_leaves_the_chunk_as_it_is_but_for_the_box():
    reference = torch.tensor([[0.3, -0.2], [1.5, 0.0], [-0.4, -3.0], [0.9, 0.9]])
    policy = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(reference), FlatWorldModel(), config())
    chunk = policy.predict_action_chunk(disc_observation([[0.5, 0.0], [-0.9, 0.3]]))
    assert torch.equal(chunk, reference.clamp(-1.0, 1.0).expand(2, -1, -1))
    in_box = [FilterStatus.UNCHANGED, FilterStatus.CLAMPED, FilterStatus.CLAMPED, FilterStatus.UNCHANGED]
    assert policy.last_chunk_diagnostics.status.tolist() == [in_box] * 2


def test_a_weakened_filter_changes_fewer_actions_of_a_chunk_heading_off_the_data():
    start = disc_observation([[0.6, 0.0]])
    changed, unfiltered_exit = {}, None
    for name, b0 in (("real", 0.0), ("weakened", -100.0)):
        policy = SafetyFilteredPolicy.from_barrier_model(
            ChunkPolicy(OUTWARD), DiscWorldModel(), config(b0=b0)
        )
        chunk = policy.predict_action_chunk(start)
        diagnostics = policy.last_chunk_diagnostics
        changed[name] = int(diagnostics.changed.sum())
        if name == "weakened":  # nothing holds it back until the imagined latent leaves the disc (B < 0)
            unfiltered_exit = float(diagnostics.barrier.min())
            assert torch.equal(chunk[0, :5], OUTWARD[:5])
            assert diagnostics.status[0, 5] == FilterStatus.BELOW_FLOOR  # the floor still catches it
        else:
            assert bool((diagnostics.barrier > 0).all())
    assert changed == {"real": 6, "weakened": 1}
    assert unfiltered_exit is not None and unfiltered_exit < 0  # the real filter had something to do


def test_an_imagined_latent_below_the_floor_gets_the_fallback_for_the_rest_of_the_chunk():
    # A margin that lets the chunk run out, a floor at B = 0.5: the imagined latent crosses it at step 2.
    settings = config(b0=-100.0, ood=OutOfDistributionConfig(barrier_floor=0.5))
    policy = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(OUTWARD), DiscWorldModel(), settings)
    chunk = policy.predict_action_chunk(disc_observation([[0.55, 0.0]]))  # B = 0.70, then 0.58, 0.44
    status = policy.last_chunk_diagnostics.status[0].tolist()
    assert status == [FilterStatus.UNCHANGED] * 2 + [FilterStatus.BELOW_FLOOR] * 4
    assert torch.equal(chunk[0, 2:], torch.zeros(4, 2))  # the default fallback: stop
    assert policy.last_chunk_diagnostics.fallback[0].tolist() == [False, False] + [True] * 4
    assert policy.episode_statistics["imagined_fallback"] == 4


def test_the_ascent_fallback_of_a_chunk_follows_the_last_trusted_gradient_along_the_imagination():
    """With FallbackConfig("ascent") an imagined latent below the floor gets c + h (a h) / ||a h|| with a the
    gradient at the chunk's last trusted (imagined) latent, and nothing imagined reaches the filter's memory."""
    from idbf_lr.filters.outcome import FallbackConfig

    settings = config(
        b0=-100.0, ood=OutOfDistributionConfig(barrier_floor=0.5), fallback=FallbackConfig(mode="ascent")
    )
    policy = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(OUTWARD), DiscWorldModel(), settings)
    chunk = policy.predict_action_chunk(disc_observation([[0.55, 0.3]]))  # B = 0.61, then 0.49: below
    diagnostics = policy.last_chunk_diagnostics
    assert diagnostics.status[0].tolist()[:2] == [FilterStatus.UNCHANGED, FilterStatus.BELOW_FLOOR]

    def ascent(x: torch.Tensor) -> torch.Tensor:  # a = -2 x, h = 1
        return -x / x.norm()

    trusted, imagined = diagnostics.latents[0, 0], diagnostics.latents[0, 1]
    torch.testing.assert_close(chunk[0, 1], ascent(trusted).float())
    assert (ascent(imagined) - ascent(trusted)).abs().max() > 0.03  # not the gradient where B is untrusted
    observed = policy.action_filter.trusted_rows.rows
    torch.testing.assert_close(torch.from_numpy(observed), -2.0 * latent_of([[0.55, 0.3]]).double())


def test_an_unusable_observation_gives_the_fallback_for_the_whole_chunk():
    policy = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(OUTWARD), DiscWorldModel(), config())
    observation = disc_observation([[0.2, 0.0], [0.2, 0.0]])
    observation["observation.image"][1] = 0.5  # a constant image: a dead camera
    chunk = policy.predict_action_chunk(observation)
    status = policy.last_chunk_diagnostics.status
    assert status[1].tolist() == [FilterStatus.OOD_OBSERVATION] + [FilterStatus.NONFINITE] * 5
    assert torch.equal(chunk[1], torch.zeros(6, 2))
    assert FilterStatus.NONFINITE not in status[0].tolist()  # the other env is imagined as usual


def test_the_first_action_is_select_actions_and_only_the_observed_step_is_committed():
    model, twin_model = DiscWorldModel(), DiscWorldModel()
    policy = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(OUTWARD), model, config())
    twin = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(OUTWARD), twin_model, config())
    views = []
    policy.live_view = type("View", (), {"log_step": lambda self, b, d: views.append(d)})()
    for position in ([[0.5, 0.0]], [[0.55, 0.1]], [[0.6, 0.1]]):
        chunk = policy.predict_action_chunk(disc_observation(position))
        action = twin.select_action(disc_observation(position))
        assert torch.equal(chunk[:, 0], action)
        assert policy.last_diagnostics is policy.last_chunk_diagnostics.first is views[-1]
    assert len(model.calls) == len(twin_model.calls) == 3  # one encode per chunk, as per select_action
    for (x_prev, u_prev), (twin_x, twin_u) in zip(model.calls, twin_model.calls, strict=True):
        assert torch.equal(x_prev, twin_x) and torch.equal(u_prev, twin_u)
    stats = policy.episode_statistics
    assert stats["env_steps"] == 3 and stats["chunks"] == 3 and stats["imagined_actions"] == 15
    assert stats["imagined_changed"] == 15  # every imagined action heads out and is projected


def test_a_finite_memory_tracker_rolls_the_chunk_from_its_reported_copy(tiny_idbf_checkpoint):
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy

    model = IDBFPolicy.from_pretrained(tiny_idbf_checkpoint).eval()
    policy = SafetyFilteredPolicy.from_barrier_model(
        ChunkPolicy(torch.full((3, 2), 0.3)), model, SafetyFilteredConfig(memory_frames=4)
    )
    twin = make_idbf_filter(model, SafetyFilteredConfig(memory_frames=4))  # fed the same steps
    assert policy.action_filter.latent.copies == twin.latent.copies == 4
    generator = torch.Generator().manual_seed(5)
    for _ in range(6):  # copies of different ages
        observation = {
            "observation.image": torch.rand(1, 3, 64, 64, generator=generator),
            "observation.state": torch.zeros(1, 2),
        }
        policy.select_action(observation)
        twin.filter(observation, torch.full((1, 2), 0.3))
    policy.predict_action_chunk(observation)
    start = policy.last_chunk_diagnostics.latents[:, 0]
    torch.testing.assert_close(start, policy.action_filter.latent.x_prev, atol=0, rtol=0)
    reported = twin.latent.encode(observation["observation.image"])  # the copy the tracker reports
    copies = twin.latent._latents[:, 0]  # (K, d) every copy's latent of this observation
    torch.testing.assert_close(start, reported, atol=1e-6, rtol=0)
    assert min(float((copies[k] - copies[0]).abs().max()) for k in range(1, 4)) > 1e-4  # they differ
    torch.testing.assert_close(
        policy.last_chunk_diagnostics.latents[:, 1], imagine_step(model, start, torch.full((1, 2), 0.3))
    )


def test_a_base_without_chunks_gives_a_chunk_of_one_and_a_filter_that_cannot_imagine_says_so():
    class Constant:
        def __call__(self, batch):
            return torch.tensor([[0.9, 0.0]]).expand(batch["observation.image"].shape[0], -1)

    policy = SafetyFilteredPolicy.from_barrier_model(Constant(), DiscBarrierModel(), config())
    twin = SafetyFilteredPolicy.from_barrier_model(Constant(), DiscBarrierModel(), config())
    observation = disc_observation([[0.7, 0.0], [0.0, 0.0]])
    chunk = policy.predict_action_chunk(observation)
    assert chunk.shape == (2, 1, 2) and torch.equal(chunk[:, 0], twin.select_action(observation))
    # A longer chunk needs a world model (the disc model has no predict) and the iDBF-QP filter.
    no_world = SafetyFilteredPolicy.from_barrier_model(ChunkPolicy(OUTWARD), DiscBarrierModel(), config())
    with pytest.raises(ValueError, match="world model to imagine it with .predict., which DiscBarrierModel"):
        no_world.predict_action_chunk(observation)
    assert no_world.action_filter.latent.steps is None  # nothing was filtered or committed
    sampling = BCDensityFilter(
        lambda batch, c: torch.ones(c.shape[:-1]), [-1, -1], [1, 1], SamplingConfig(threshold=0.5)
    )
    baseline = SafetyFilteredPolicy(config(), ChunkPolicy(OUTWARD), sampling)
    with pytest.raises(
        ValueError, match="needs the iDBF-QP filter .* not BCDensityFilter: call select_action"
    ):
        baseline.predict_action_chunk(observation)


# ---- chunked LeRobot policies: ACT's queue and Diffusion's history --------------------------------------


def tiny_act(chunk_size: int, n_action_steps: int):
    """A randomly initialised LeRobot ACT whose actions lean outward (+0.8 in x) and its processors."""
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    from tests.tiny_models import tiny_act_config

    act_config = tiny_act_config(chunk_size=chunk_size, n_action_steps=n_action_steps)
    torch.manual_seed(0)
    act = ACTPolicy(act_config).eval()
    stats = {
        "observation.image": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.2)},
        "observation.state": {"mean": torch.zeros(2), "std": torch.ones(2)},
        "action": {"mean": torch.tensor([0.8, 0.0]), "std": torch.full((2,), 0.5)},
    }
    pre, post = make_pre_post_processors(act_config, dataset_stats=stats)
    return act, pre, post


def tiny_diffusion():
    """A randomly initialised LeRobot Diffusion policy: 2 observations of history, 3 actions per refill."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    diffusion_config = DiffusionConfig(
        input_features={
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 8, 8)),
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        n_obs_steps=2,
        horizon=8,
        n_action_steps=3,
        crop_shape=None,
        pretrained_backbone_weights=None,
        use_group_norm=True,
        spatial_softmax_num_keypoints=4,
        down_dims=(16, 32),
        kernel_size=3,
        n_groups=4,
        diffusion_step_embed_dim=16,
        num_train_timesteps=4,
        num_inference_steps=2,
        device="cpu",
    )
    torch.manual_seed(0)
    diffusion = DiffusionPolicy(diffusion_config).eval()
    box = {"min": -torch.ones(2), "max": torch.ones(2), "mean": torch.zeros(2), "std": torch.ones(2)}
    stats = {
        "observation.image": {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.2)},
        "observation.state": box,
        "action": box,
    }
    pre, post = make_pre_post_processors(diffusion_config, dataset_stats=stats)
    return diffusion, pre, post


def positions_along(steps: int) -> list[list[list[float]]]:
    """Two envs near the disc's edge, moving a little each step (so each step's observation differs)."""
    return [[[0.8 + 0.01 * k, 0.05 * k], [-0.3, 0.85 - 0.01 * k]] for k in range(steps)]


def test_act_with_an_action_queue_each_executed_action_is_filtered_with_its_own_observation():
    act, pre, post = tiny_act(chunk_size=5, n_action_steps=3)
    reference_act = copy.deepcopy(act)
    model_calls = []
    act.model.register_forward_hook(lambda module, args, out: model_calls.append(1))
    policy = SafetyFilteredPolicy.from_barrier_model(act, DiscBarrierModel(), config(), pre, post)
    twin = make_idbf_filter(DiscBarrierModel(), config())  # the filter, fed the queue by hand
    policy.reset()
    queue, statuses, moved = None, [], 0
    for k, position in enumerate(positions_along(7)):
        observation = disc_observation(position)
        with torch.inference_mode():
            action = policy.select_action(dict(observation))
            if k % 3 == 0:  # ACT predicts a chunk from this observation and executes its first 3 actions
                raw = reference_act.predict_action_chunk(pre(dict(observation)))[:, :3]
                queue = [post(raw[:, i]) for i in range(3)]
        assert len(act._action_queue) == 2 - k % 3  # the queue advanced by exactly one action
        queued = queue[k % 3]
        expected, diagnostics = twin.filter(observation, queued)
        torch.testing.assert_close(action, expected, atol=0, rtol=0)
        torch.testing.assert_close(policy.last_diagnostics.u_ref, queued.double(), atol=0, rtol=0)
        statuses += policy.last_diagnostics.status.tolist()
        moved += int((action != queued).any(dim=1).sum())
    assert len(model_calls) == 3  # a new chunk at steps 0, 3 and 6 only
    assert FilterStatus.PROJECTED in statuses and moved > 0  # the barrier acted on queued actions


def test_acts_whole_chunk_through_predict_action_chunk_is_filtered_along_the_imagined_rollout():
    act, pre, post = tiny_act(chunk_size=5, n_action_steps=3)
    reference_act = copy.deepcopy(act)
    policy = SafetyFilteredPolicy.from_barrier_model(act, DiscWorldModel(), config(), pre, post)
    start = [[0.8, 0.0], [-0.3, 0.85]]
    with torch.inference_mode():
        chunk = policy.predict_action_chunk(disc_observation(start))
        raw = reference_act.predict_action_chunk(pre(disc_observation(start)))
    assert chunk.shape == (2, 5, 2)  # the whole chunk, not n_action_steps of it
    u_ref = torch.stack([post(raw[:, t]) for t in range(5)], dim=1)
    torch.testing.assert_close(policy.last_chunk_diagnostics.u_ref, u_ref, atol=0, rtol=0)
    x = latent_of(start).double()
    for t in range(5):
        expected = disc_projection(x, u_ref[:, t].double())
        box = ((expected >= -1) & (expected <= 1)).all(dim=1)  # where the box is not active: exact
        torch.testing.assert_close(chunk[box, t].double(), expected[box], atol=1e-6, rtol=0)
        x = x + DT * chunk[:, t].double()
    assert bool(policy.last_chunk_diagnostics.changed.any())


def test_diffusion_with_observation_history_through_select_action_and_reset_clears_both_states():
    diffusion, pre, post = tiny_diffusion()
    reference = copy.deepcopy(diffusion)
    policy = SafetyFilteredPolicy.from_barrier_model(diffusion, DiscBarrierModel(), config(), pre, post)
    twin = make_idbf_filter(DiscBarrierModel(), config())
    positions = positions_along(5)

    def run(steps: range) -> None:
        for k in steps:
            observation = disc_observation(positions[k])
            torch.manual_seed(100 + k)  # the same diffusion noise for the wrapped policy and the reference
            with torch.inference_mode():
                action = policy.select_action(dict(observation))
            torch.manual_seed(100 + k)
            with torch.inference_mode():
                queued = post(reference.select_action(pre(dict(observation))))
            expected, _ = twin.filter(observation, queued)
            torch.testing.assert_close(action, expected, atol=0, rtol=0)
            history = diffusion._queues["observation.state"]
            assert len(history) == 2  # n_obs_steps of history
            expected_history = positions[max(k - 1, steps.start)]  # the first step is copied twice
            torch.testing.assert_close(
                history[0], pre(disc_observation(expected_history))["observation.state"]
            )

    policy.reset()
    reference.reset()
    run(range(0, 4))
    assert len(diffusion._queues["action"]) == 2  # 3 per refill: refilled at step 0 and step 3
    assert policy.action_filter.latent.steps.tolist() == [4, 4]
    policy.reset()
    assert all(len(queue) == 0 for queue in diffusion._queues.values())  # the base's queues
    assert policy.action_filter.latent.steps is None  # and the filter's latent
    reference.reset()
    twin.reset()
    run(range(4, 5))  # from a fresh start again: equal to a fresh reference and a fresh filter


def test_the_traced_world_model_step_gives_the_eager_numbers_nan_rows_and_follows_the_weights(
    tiny_idbf_checkpoint,
):
    from idbf_lr.filters.chunks import WorldModelStep
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy

    model = IDBFPolicy.from_pretrained(tiny_idbf_checkpoint).eval()
    step = WorldModelStep(model)
    assert step.traced
    generator = torch.Generator().manual_seed(7)
    x = torch.randn(3, model.latent_dim, generator=generator)
    u = torch.rand(3, 2, generator=generator) * 2 - 1
    torch.testing.assert_close(step(x, u), imagine_step(model, x, u), atol=0, rtol=0)
    x[1, 0] = float("nan")
    out = step(x, u)
    assert bool(out[1].isnan().all()) and bool(torch.isfinite(out[[0, 2]]).all())
    torch.testing.assert_close(out[[0, 2]], imagine_step(model, x, u)[[0, 2]], atol=0, rtol=0)
    with torch.no_grad():  # new weights in place: the frozen graph is stale and is traced again
        for parameter in model.parameters():
            parameter.mul_(1.5)
    x = torch.randn(3, model.latent_dim, generator=generator)
    torch.testing.assert_close(step(x, u), imagine_step(model, x, u), atol=0, rtol=0)
    model.config.ode_method = "dopri5"  # an adaptive integrator's step count depends on the input
    assert not WorldModelStep(model).traced
    assert not WorldModelStep(DiscWorldModel()).traced  # no integrator named: eager


def test_diffusions_chunk_asked_first_fills_its_history_as_select_action_would():
    diffusion, pre, post = tiny_diffusion()
    reference = copy.deepcopy(diffusion)
    policy = SafetyFilteredPolicy.from_barrier_model(diffusion, DiscWorldModel(), config(), pre, post)
    policy.reset()
    reference.reset()
    positions = positions_along(2)
    for k, position in enumerate(positions):  # a chunk per observation, as LeRobot's policy server asks
        observation = disc_observation(position)
        torch.manual_seed(200 + k)
        with torch.inference_mode():
            chunk = policy.predict_action_chunk(dict(observation))
        torch.manual_seed(200 + k)
        with torch.inference_mode():
            reference._queues["action"].clear()  # make the reference predict a fresh chunk here
            first = post(reference.select_action(pre(dict(observation))))
        assert chunk.shape == (2, 3, 2)  # n_action_steps actions
        torch.testing.assert_close(policy.last_chunk_diagnostics.u_ref[:, 0], first, atol=0, rtol=0)
        history = diffusion._queues["observation.state"]
        torch.testing.assert_close(history[-1], pre(disc_observation(position))["observation.state"])
        torch.testing.assert_close(
            history[0], pre(disc_observation(positions[max(k - 1, 0)]))["observation.state"]
        )
