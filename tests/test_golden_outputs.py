"""The shipped filters and the iDBF loss give the numbers they gave when ``tests/golden`` was recorded.

``tests/golden/shipped_outputs.npz`` holds, per env, a fixed set of rendered observations (2 envs x 24
steps of demonstrator rollouts), reference actions, and what the shipped ``policies/<env>/idbf`` filter
returned for them (u, B, QP status, residual; traced and eager), the two sampling baselines' actions,
and the idbf training loss on a fixed batch of three 9-frame sequences; and the shipped filters with their
out-of-distribution fallback on over the same inputs with three faults (a dead camera, a NaN pixel, a NaN
action). Any refactor must keep them to ``TOL``; re-record (``python -m tests.golden.record <env>``) only when
a shipped policy changes on purpose, and say so in the commit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from idbf_lr import OutOfDistributionConfig, load_policy
from idbf_lr.certificate.lie import ClassK
from idbf_lr.envs.spec import images_to_tensor
from idbf_lr.filters.barrier_filter import IDBFQPFilter
from idbf_lr.filters.baselines import BCDensityFilter, EnsembleVarianceFilter, SamplingConfig
from idbf_lr.filters.outcome import OneEnvDiagnostics

REPO = Path(__file__).resolve().parents[1]
GOLDEN = np.load(REPO / "tests" / "golden" / "shipped_outputs.npz")
STEPS, ENVS = 24, 2
# float32 networks differ by ~1e-6 between machines and torch builds: 1e-5 still catches any change to the maths.
TOL = 1e-5


def shipped(env: str, kind: str):
    return load_policy(REPO / "policies" / env / kind, kind)


def observations(env: str) -> torch.Tensor:
    """(T, B, 3, 64, 64) float images in [0, 1] of the first two recorded rollouts."""
    images = GOLDEN[f"{env}_images"][:ENVS]  # (B, T, 64, 64, 3) uint8
    return torch.stack([images_to_tensor(images[:, t]) for t in range(STEPS)])


def states_by_step(env: str) -> torch.Tensor:
    """(T, B, s) recorded states of the same rollouts (read by a world model with proprioception)."""
    return torch.from_numpy(GOLDEN[f"{env}_states"][:ENVS]).transpose(0, 1)


@pytest.fixture(scope="module", params=["nav", "driving"])
def env(request) -> str:
    return request.param


def faulty_inputs(env: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The recorded observations, states and reference actions with three faults a robot meets: a dead
    camera (step 5, env 0), a NaN reference action (step 9, env 1) and a NaN pixel (step 13, env 1)."""
    images, states = observations(env), states_by_step(env)
    u_ref = torch.from_numpy(GOLDEN[f"{env}_u_ref"]).clone()
    images[5, 0] = 0.0
    u_ref[9, 1, 0] = float("nan")
    images[13, 1, 0, 3, 3] = float("nan")
    return images, states, u_ref


def fallback_filter(env: str, barrier_floor: float) -> IDBFQPFilter:
    """The shipped filter as an evaluation builds it: the checkpoint's margin, memory and settle steps, the
    env's fallback action and the out-of-distribution fallback on, with ``barrier_floor``."""
    from idbf_lr.eval.evaluate import env_filter_config
    from idbf_lr.filters.barrier_filter import make_idbf_filter

    return make_idbf_filter(shipped(env, "idbf").policy, env_filter_config(env, barrier_floor=barrier_floor))


@pytest.mark.parametrize("barrier_floor", [0.0, 0.3])
def test_shipped_filter_with_its_fallback_on_is_unchanged(env, barrier_floor):
    flt = fallback_filter(env, barrier_floor)
    images, states, u_ref = faulty_inputs(env)
    tag = f"{env}_fallback_floor{barrier_floor:g}_{{}}"
    for t in range(STEPS):
        u, diagnostics = flt.filter(
            {"observation.image": images[t], "observation.state": states[t]}, u_ref[t]
        )
        np.testing.assert_allclose(u.numpy(), GOLDEN[tag.format("u")][t], atol=TOL, rtol=0)
        np.testing.assert_allclose(diagnostics.barrier.numpy(), GOLDEN[tag.format("B")][t], atol=TOL, rtol=0)
        np.testing.assert_array_equal(diagnostics.status.numpy(), GOLDEN[tag.format("status")][t])


def test_shipped_filter_one_env_at_a_time_gives_the_recorded_batch(env):
    """Each recorded env alone (batch 1: the one-env path in Python floats) gives its column of the recording,
    with the fallback on and off. The networks at batch 1 differ from batch 2 by ~1e-6 in B, which the QP can
    turn into ~5e-5 in u (driving), hence u to 1e-4; the one-env path itself equals the NumPy path bit for bit
    (tests/filters/test_one_env_path.py)."""
    images, states, u_ref = faulty_inputs(env)
    tag = f"{env}_fallback_floor0.3_{{}}"
    for column in range(images.shape[1]):
        flt = fallback_filter(env, 0.3)
        for t in range(STEPS):
            batch = {
                "observation.image": images[t][column : column + 1],
                "observation.state": states[t][column : column + 1],
            }
            u, diagnostics = flt.filter(batch, u_ref[t][column : column + 1])
            np.testing.assert_allclose(
                u.numpy(), GOLDEN[tag.format("u")][t][column : column + 1], atol=1e-4, rtol=0
            )
            np.testing.assert_array_equal(
                diagnostics.status.numpy(), GOLDEN[tag.format("status")][t][column : column + 1]
            )
    idbf = shipped(env, "idbf").policy
    images, u_ref, states = observations(env), torch.from_numpy(GOLDEN[f"{env}_u_ref"]), states_by_step(env)
    tag = f"{env}_filter_{{}}_trace1"
    for column in range(images.shape[1]):
        flt = IDBFQPFilter(idbf, [-1, -1], [1, 1], ood=OutOfDistributionConfig.off())
        for t in range(STEPS):
            batch = {
                "observation.image": images[t][column : column + 1],
                "observation.state": states[t][column : column + 1],
            }
            u, diagnostics = flt.filter(batch, u_ref[t][column : column + 1])
            assert isinstance(diagnostics, OneEnvDiagnostics)
            np.testing.assert_allclose(
                u.numpy(), GOLDEN[tag.format("u")][t][column : column + 1], atol=1e-4, rtol=0
            )
            np.testing.assert_allclose(
                diagnostics.barrier.numpy(), GOLDEN[tag.format("B")][t][column : column + 1], atol=TOL, rtol=0
            )


@pytest.mark.parametrize("trace", [True, False])
def test_shipped_idbf_filter_outputs_are_unchanged(env, trace):
    idbf = shipped(env, "idbf").policy
    # The checkpoint's alpha and margin b0; no out-of-distribution fallback (added after the recording).
    flt = IDBFQPFilter(idbf, [-1, -1], [1, 1], trace=trace, ood=OutOfDistributionConfig.off())
    assert flt.class_k == ClassK(alpha=idbf.alpha, b0=idbf.filter_margin)
    images, u_ref = observations(env), torch.from_numpy(GOLDEN[f"{env}_u_ref"])
    states = states_by_step(env)
    tag = f"{env}_filter_{{}}_trace{int(trace)}"
    for t in range(STEPS):
        u, diagnostics = flt.filter(
            {"observation.image": images[t], "observation.state": states[t]}, u_ref[t]
        )
        np.testing.assert_allclose(u.numpy(), GOLDEN[tag.format("u")][t], atol=TOL, rtol=0)
        np.testing.assert_allclose(diagnostics.barrier.numpy(), GOLDEN[tag.format("B")][t], atol=TOL, rtol=0)
        np.testing.assert_array_equal(diagnostics.status.numpy(), GOLDEN[tag.format("status")][t])
        np.testing.assert_allclose(
            diagnostics.residual_before.numpy(), GOLDEN[tag.format("residual")][t], atol=TOL, rtol=0
        )


def baseline_filters(env: str) -> tuple[EnsembleVarianceFilter, BCDensityFilter]:
    """The two sampling baselines of the recording, on the shipped checkpoints of ``env``."""
    idbf = shipped(env, "idbf").policy
    bc, bc_pre, _ = shipped(env, "bc_density")
    ensemble = EnsembleVarianceFilter(
        idbf,
        lambda x, c: idbf.ensemble_velocity(x, c)[1],
        [-1, -1],
        [1, 1],
        SamplingConfig(threshold=0.001, n_candidates=50, seed=0),
    )
    density = BCDensityFilter(
        lambda batch, c: bc.density(bc_pre({"observation.state": batch["observation.state"]}), c),
        [-1, -1],
        [1, 1],
        SamplingConfig(threshold=0.35, n_candidates=50, seed=0),
    )
    return ensemble, density


def loss_batch(env: str) -> dict[str, torch.Tensor]:
    """The fixed training batch: three 9-frame sequences of the recorded rollouts."""
    images = GOLDEN[f"{env}_images"][2:5, :9]  # (3, 9, 64, 64, 3)
    return {
        "observation.image": torch.stack([images_to_tensor(seq) for seq in images]),
        "action": torch.from_numpy(GOLDEN[f"{env}_actions"][2:5, :9]),
        "observation.state": torch.from_numpy(GOLDEN[f"{env}_states"][2:5, :9]),
    }


def test_sampling_baselines_pick_the_same_actions(env):
    ensemble, density = baseline_filters(env)
    images, u_ref = observations(env), torch.from_numpy(GOLDEN[f"{env}_u_ref"])
    states = states_by_step(env)
    for t in range(STEPS):
        u_ens = ensemble.filter({"observation.image": images[t], "observation.state": states[t]}, u_ref[t])[0]
        u_bc = density.filter({"observation.state": states[t]}, u_ref[t])[0]
        np.testing.assert_allclose(u_ens.numpy(), GOLDEN[f"{env}_ensemble_u"][t], atol=TOL, rtol=0)
        np.testing.assert_allclose(u_bc.numpy(), GOLDEN[f"{env}_bc_u"][t], atol=TOL, rtol=0)


@pytest.mark.parametrize(
    ("frozen", "active"), [(True, False), (False, False), (True, True)], ids=["frozen", "joint", "all-active"]
)
def test_idbf_loss_on_a_fixed_batch_is_unchanged(env, frozen, active):
    idbf = shipped(env, "idbf").policy
    idbf.config.bc_density_path = str(REPO / "policies" / env / "bc_density")
    idbf.config.freeze_world_model = frozen
    idbf.config.warmup_frames = 0  # the fixed batch holds 9-frame sequences (N_dyn * T_pred + 1)
    if active:  # every hinge active, so the Lie derivative enters the loss
        idbf.config.eps_safe, idbf.config.eps_ascent = 1.0, 10.0
    batch = loss_batch(env)
    idbf.train()
    torch.manual_seed(0)
    loss, logs = idbf.forward(batch)
    tag = f"{env}_loss_frozen{int(frozen)}_active{int(active)}"
    assert float(loss.detach()) == pytest.approx(float(GOLDEN[tag]), abs=TOL)
    recorded = {k[len(tag) + 5 :]: float(GOLDEN[k]) for k in GOLDEN.files if k.startswith(tag + "_log_")}
    assert set(logs) == set(recorded)
    for key, value in recorded.items():
        assert logs[key] == pytest.approx(value, abs=TOL, nan_ok=True), key
