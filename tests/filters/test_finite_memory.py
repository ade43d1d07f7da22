"""A latent with finite memory (``LatentTracker(memory_frames=...)``) and the settle steps after a reset: the filter's
latent never holds more frames than it was trained on, and a latent still starting up is not called
out of distribution."""

from __future__ import annotations

import pytest
import torch

from idbf_lr import FilterStatus, OutOfDistributionConfig
from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.latent import LatentTracker
from tests.filters.analytic_models import DiscBarrierModel, position_image


class FrameCounter(DiscBarrierModel):
    """Latent (count, 0): ``x_k = x_{k-1} + (1, 0)``, the number of frames seen since ``x = 0``.

    ``B = 1 - ||x||^2 / 100`` (0 after 10 frames) and the disc model's ``f = 0``, ``g = I``."""

    def encode(self, image: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        return x_prev + torch.tensor([1.0, 0.0], dtype=x_prev.dtype)

    def barrier(self, x: torch.Tensor) -> torch.Tensor:
        return 1.0 - (x**2).sum(dim=-1) / 100.0


def frames_seen(tracker, steps: int, batch: int = 1) -> list[list[float]]:
    """The reported frame count per step, ``steps x batch``."""
    image, seen = position_image(torch.zeros(batch, 2)), []
    for _ in range(steps):
        x = tracker.encode(image)
        seen.append(x[:, 0].tolist())
        tracker.commit(x, torch.zeros(batch, 2))
    return seen


def test_finite_memory_latent_holds_between_three_quarters_and_all_of_its_frames():
    tracker = LatentTracker(FrameCounter(), memory_frames=8, copies=4)
    seen = [s[0] for s in frames_seen(tracker, 60)]
    assert seen[:8] == [1, 2, 3, 4, 5, 6, 7, 8]  # young episodes: the plain recursion
    assert set(seen[8:]) == {7.0, 8.0}
    assert frames_seen(LatentTracker(FrameCounter()), 60)[-1] == [60.0]  # unbounded, for contrast


@pytest.mark.parametrize(("memory_frames", "copies"), [(8, 4), (10, 3), (40, 4)])
def test_one_env_and_a_batch_keep_the_same_copies_and_report_the_same_one(memory_frames, copies):
    """A one-env tracker works out ages, the reported copy and the restarts in Python ints, a batch in NumPy:
    the same numbers, over several cycles and a reset."""
    single, batch = (
        LatentTracker(FrameCounter(), memory_frames=memory_frames, copies=copies) for _ in range(2)
    )
    for step in range(3 * memory_frames + 5):
        if step == memory_frames + 2:
            single.reset()
            batch.reset([0])
        reports = []
        for tracker, n in ((single, 1), (batch, 2)):
            image, x_prevs, u_prevs, oldest = tracker.histories(position_image(torch.zeros(n, 2)))
            latents = x_prevs + torch.tensor([1.0, 0.0])  # FrameCounter, every copy
            x = latents[oldest, torch.arange(n)]
            tracker.commit(x, torch.zeros(n, 2), latents=latents)
            reports.append((oldest[0].item(), x[0].tolist(), tracker.x_prevs[:, 0].tolist()))
        assert reports[0] == reports[1], step
    assert batch.steps[1] == 3 * memory_frames + 5  # env 1 was never reset


def test_reset_of_one_env_restarts_only_its_memory():
    tracker = LatentTracker(FrameCounter(), memory_frames=8, copies=4)
    frames_seen(tracker, 20, batch=2)
    tracker.reset([1])
    seen = frames_seen(tracker, 3, batch=2)
    assert [s[1] for s in seen] == [1.0, 2.0, 3.0]
    assert all(s[0] in (7.0, 8.0) for s in seen)


def test_finite_memory_rejects_fewer_frames_than_trackers():
    with pytest.raises(ValueError, match="memory_frames"):
        LatentTracker(FrameCounter(), memory_frames=3, copies=4)


def test_filter_with_finite_memory_keeps_the_barrier_of_a_bounded_latent():
    image = {"observation.image": position_image(torch.zeros(1, 2))}
    unbounded = IDBFQPFilter(FrameCounter(), [-1.0, -1.0], [1.0, 1.0])
    bounded = IDBFQPFilter(FrameCounter(), [-1.0, -1.0], [1.0, 1.0], memory_frames=8)
    for _ in range(40):
        _, plain = unbounded.filter(image, torch.zeros(1, 2))
        _, finite = bounded.filter(image, torch.zeros(1, 2))
    assert plain.status.tolist() == [FilterStatus.BELOW_FLOOR]  # 40 frames: B = -15
    assert finite.status.tolist() == [FilterStatus.UNCHANGED] and finite.barrier.item() >= 1 - 0.64


def test_memory_frames_default_comes_from_the_checkpoint():
    model = FrameCounter()
    model.filter_memory_frames = 8
    assert IDBFQPFilter(model, [-1.0, -1.0], [1.0, 1.0]).latent.memory_frames == 8
    assert IDBFQPFilter(model, [-1.0, -1.0], [1.0, 1.0], memory_frames=0).latent.copies == 1
    with pytest.raises(ValueError, match="memory_frames"):
        IDBFQPFilter(model, [-1.0, -1.0], [1.0, 1.0], memory_frames=-1)


class ColdStart(DiscBarrierModel):
    """B = -1 on the first frame after ``x = 0`` (a latent still starting up), the disc's B after."""

    def encode(self, image: torch.Tensor, x_prev: torch.Tensor, u_prev: torch.Tensor) -> torch.Tensor:
        started = (x_prev.abs().sum(dim=1, keepdim=True) > 0).to(x_prev.dtype)
        return started * (4.0 * image[:, 0, 0, :2] - 2.0) + (1 - started) * torch.tensor([1.5, 1.0])


def test_settle_steps_keep_a_starting_latent_from_triggering_the_fallback():
    image = {"observation.image": position_image([[0.5, 0.0]])}
    u_ref = torch.tensor([[-0.5, 0.0]])
    strict = IDBFQPFilter(ColdStart(), [-1.0, -1.0], [1.0, 1.0])
    _, first = strict.filter(image, u_ref)
    assert first.status.tolist() == [FilterStatus.BELOW_FLOOR]
    settling = IDBFQPFilter(
        ColdStart(), [-1.0, -1.0], [1.0, 1.0], ood=OutOfDistributionConfig(settle_steps=1)
    )
    _, first = settling.filter(image, u_ref)
    _, second = settling.filter(image, u_ref)
    assert first.barrier.item() < 0 and first.status.tolist() != [FilterStatus.BELOW_FLOOR]
    assert second.status.tolist() == [FilterStatus.UNCHANGED]
    settling.reset([0])  # a new episode settles again
    _, again = settling.filter(image, u_ref)
    assert again.status.tolist() != [FilterStatus.BELOW_FLOOR]
    far = {"observation.image": position_image([[1.5, 0.0]])}
    _, off_data = settling.filter(far, u_ref)  # settled: B < 0 is off the data again
    assert off_data.status.tolist() == [FilterStatus.BELOW_FLOOR]


def test_settle_steps_default_comes_from_the_checkpoint():
    model = ColdStart()
    model.filter_settle_steps = 2
    assert IDBFQPFilter(model, [-1.0, -1.0], [1.0, 1.0]).settle_steps == 2
    ood = OutOfDistributionConfig(settle_steps=0)
    assert IDBFQPFilter(model, [-1.0, -1.0], [1.0, 1.0], ood=ood).settle_steps == 0
    with pytest.raises(ValueError, match="settle_steps"):
        OutOfDistributionConfig(settle_steps=-1)


def test_track_sequence_follows_the_tracker_of_each_memory():
    from idbf_lr.filters.latent import track_sequence

    images, actions = position_image(torch.zeros(30, 2)), torch.zeros(30, 2)
    unbounded = track_sequence(FrameCounter(), images, actions)
    bounded = track_sequence(FrameCounter(), images, actions, memory_frames=8)
    assert unbounded[:, 0].tolist() == [float(k + 1) for k in range(30)]
    assert set(bounded[8:, 0].tolist()) == {7.0, 8.0}


def test_track_sequence_equals_the_world_models_own_sequence_encoding():
    from idbf_lr.filters.latent import track_sequence
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
    from tests.tiny_models import tiny_idbf_config

    torch.manual_seed(0)
    config = tiny_idbf_config(encoder_prior="dynamics", proprio_state_indices=[1], proprio_in_latent=True)
    policy = IDBFPolicy(config).eval()
    images, actions, states = torch.rand(6, 3, 64, 64), torch.rand(6, 2) * 2 - 1, torch.rand(6, 2)
    with torch.no_grad():
        expected = policy.model.encode_sequence(images[None], actions[None], states[None])[0]
    torch.testing.assert_close(track_sequence(policy.model, images, actions, states), expected)


def test_batched_copies_give_the_latents_of_one_encoder_call_per_copy():
    from idbf_lr.policies.idbf.modeling_idbf import IDBFPolicy
    from tests.tiny_models import tiny_idbf_config

    torch.manual_seed(0)
    config = tiny_idbf_config(encoder_prior="dynamics", proprio_state_indices=[1], proprio_in_latent=True)
    policy = IDBFPolicy(config).eval()

    class OneCallPerCopy:  # the same encoder without encode_histories
        latent_dim, action_dim, uses_proprio, config = (
            policy.latent_dim,
            policy.action_dim,
            True,
            policy.config,
        )

        def encode(self, *args, **kwargs):
            return policy.encode(*args, **kwargs)

    batched = LatentTracker(policy, memory_frames=8)
    one_by_one = LatentTracker(OneCallPerCopy(), memory_frames=8)
    for _ in range(20):
        image, state, u = torch.rand(3, 3, 64, 64), torch.rand(3, 2), torch.rand(3, 2) * 2 - 1
        x, y = batched.encode(image, state), one_by_one.encode(image, state)
        torch.testing.assert_close(x, y, atol=1e-5, rtol=1e-5)
        batched.commit(x, u)
        one_by_one.commit(y, u)


def test_with_settle_steps_a_dead_camera_restarts_the_latent_and_the_settling():
    model = ColdStart()
    flt = IDBFQPFilter(model, [-1.0, -1.0], [1.0, 1.0], ood=OutOfDistributionConfig(settle_steps=1))
    image = {"observation.image": position_image([[0.5, 0.0]])}
    dead = {"observation.image": torch.full((1, 3, 8, 8), 0.5)}
    u_ref = torch.tensor([[-0.5, 0.0]])
    flt.filter(image, u_ref)
    _, settled = flt.filter(image, u_ref)
    assert settled.status.tolist() == [FilterStatus.UNCHANGED]
    _, blind = flt.filter(dead, u_ref)
    assert blind.status.tolist() == [FilterStatus.OOD_OBSERVATION]
    _, back = flt.filter(image, u_ref)  # from x = 0 again (B = -1), settling: no fallback on B
    assert back.barrier.item() < 0 and back.status.tolist() != [FilterStatus.BELOW_FLOOR]
    without = IDBFQPFilter(ColdStart(), [-1.0, -1.0], [1.0, 1.0])  # no settling: the last latent is kept
    for observation in (image, image, dead):
        without.filter(observation, u_ref)
    _, kept = without.filter(image, u_ref)
    assert kept.barrier.item() > 0
