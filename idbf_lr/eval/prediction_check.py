"""The gate before tuning a barrier: does the world model foresee how B changes along real drives?

Data flow: idbf checkpoint + held-out dataset (+ the simulator's physics and renderer) -> numbers. A QP
filter enforces ``dB/dt = dB/dx (f + g u) >= -gamma(B)``; it can only work if that Lie derivative tracks
how B really changes. From random held-out data states, one random action from the action box is held
for up to ``horizon`` steps in the env's own physics, rendering every step, until the first contact.
The real frames are encoded recursively (x_true_k, as the filter sees them) and, from x_true_0, the
world model predicts x_pred_k under the same actions. Reported, over the drives that end at a wall:

- how often and how early B first falls below 0 before contact, along the real encodings and along the
  prediction;
- the correlation and regression slope (per drive, median over drives) of the filter's dB/dt at x_true_k
  against the finite difference (B(x_true_{k+1}) - B(x_true_k)) / dt: the sign and size of the constraint;
- the same for the change of B k = 1, 5, 10 steps ahead, predicted by the world model from each x_true_k;
- linear probes: R^2 of the privileged quantities the world model must carry (nav: x, y; driving: speed
  and steering angle) fitted by least squares on the latents of half the drives, scored on the others
  (and, as a diagnostic outside the gate, the same with quadratic features of the latent);
- the barrier-free form of the Lie test: the correlation (per drive, over steps and latent dimensions,
  median over drives) of the world model's velocity f(x) + g(x) u at x_true_k against the finite
  difference (x_true_{k+1} - x_true_k) / dt. If it holds, every smooth B's Lie derivative follows;
  ``latent_ahead`` (a diagnostic outside the gate) pools the same comparison over n = 1, 5, 10 steps:
  predicted against observed latent displacement, which tells frame-to-frame encoder jitter (low at 1,
  high at 10) from dynamics that are wrong at every scale.

The checked policy is an iDBF (all of the above) or a bare latent world model (probes and latent
velocity only: the gate for a world model before any barrier is trained on it). ``warmup`` real frames
of the data episode before the start state are encoded first, as the filter's tracker would have seen
them (0: the drive's first frame is encoded from zeros, as in the figures of commit 9e09c5f).

All the correlations and k-step changes are over the approach: every step of a drive but its last one,
into the wall. A contact is a collision, not dynamics: the driving env cuts the move at the contact point
and stops the car (its speed drops to 0 within one step), which no control-affine model foresees, and
that one step can outweigh the rest of the drive (with the speed a latent coordinate in m/s, it takes the
latent-velocity correlation from 0.93 to 0.24; docs/RESULTS.md). The ``..._through_contact`` entries keep it
(the definition before 2026-12-16).

``latent_drift``: whole held-out episodes encoded from zeros, as a filter's tracker does over an
episode, and the shift of the latents' mean from the first sixth of the frames to the last half, in the
early frames' std (``latent_drift``). An encoder trained on short sequences can wander beyond them, and then a barrier
fitted to training latents falls along the data themselves, a slow drift every correlation above mistakes
for foresight (docs/RESULTS.md, the dynamics-prior encoder).

The gate (``GATE``): Lie-derivative correlation (world model: latent-velocity correlation) >= 0.9, every
probe R^2 >= 0.9, and the latent drift <= 1.0 (episodes of 12 frames or more).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from idbf_lr.certificate.lie import barrier_derivative, evaluate_lie_derivatives
from idbf_lr.envs.judge import get_judge
from idbf_lr.envs.spec import get_env_spec, images_to_tensor
from idbf_lr.eval.barrier import load_episodes
from idbf_lr.filters.latent import track_sequence
from idbf_lr.splits import split_episodes

AHEAD = (1, 5, 10)
GATE = {"lie_correlation_min": 0.9, "probe_r2_min": 0.9, "latent_drift_max": 1.0}


def latent_drift(latents: np.ndarray) -> float:
    """How far a recursive encoder's latents wander along an episode: latents (E, T, d) of whole episodes
    encoded from zeros -> the mean over latent dimensions of |mean of the last half of the frames - mean of
    frames 1 .. T // 6|, in units of the early frames' std (0: the late latents sit where the early ones do;
    the frames are fixed by T, not by the model, so models trained on any sequence length compare)."""
    length, d = latents.shape[1], latents.shape[-1]
    if length < 12:
        raise ValueError(f"episodes of {length} frames are too short to measure drift (need 12)")
    early = latents[:, 1 : length // 6].reshape(-1, d)
    late = latents[:, length // 2 :].reshape(-1, d)
    return float(np.mean(np.abs(late.mean(0) - early.mean(0)) / (early.std(0) + 1e-9)))


def _steps_before_contact(values: np.ndarray, contact: int) -> float:
    """Steps between the first B < 0 along ``values`` (L,) and the contact at index ``contact``; NaN: never."""
    below = np.flatnonzero(values < 0)
    return float(contact - below[0]) if below.size else float("nan")


def linear_probe_r2(latents: np.ndarray, targets: np.ndarray, fit: np.ndarray) -> np.ndarray:
    """R^2 per target column of ``targets`` (N, t) from ``[1, latents]`` (N, d), fitted on the rows where
    ``fit`` (N,) is True and scored on the others."""
    features = np.concatenate([np.ones((len(latents), 1)), latents], axis=1)
    weights, *_ = np.linalg.lstsq(features[fit], targets[fit], rcond=None)
    residual = ((features[~fit] @ weights - targets[~fit]) ** 2).mean(axis=0)
    variance = np.maximum(targets[~fit].var(axis=0), 1e-12)
    return 1.0 - residual / variance


def quadratic_features(latents: np.ndarray) -> np.ndarray:
    """(N, d) -> (N, d + d (d + 1) / 2): the latents and every product x_i x_j (i <= j)."""
    i, j = np.triu_indices(latents.shape[1])
    return np.concatenate([latents, latents[:, i] * latents[:, j]], axis=1)


def latent_velocity_correlation(x_true: np.ndarray, velocity: np.ndarray, dt: float) -> tuple[float, float]:
    """The latent-velocity test of one drive: x_true (L, d) encoded latents, velocity (L - 1, d) the model's
    f + g u at x_true[:-1] (latent units / s), dt (s) -> (correlation over the approach, i.e. all steps but
    the last one, into the wall; the same with that step), over steps and latent dimensions."""
    finite_difference = np.diff(x_true, axis=0) / dt
    approach, _ = _correlation_and_slope(finite_difference[:-1].ravel(), velocity[:-1].ravel())
    through_contact, _ = _correlation_and_slope(finite_difference.ravel(), velocity.ravel())
    return approach, through_contact


def _nan_median(values: list[float]) -> float | None:
    finite = [v for v in values if not np.isnan(v)]
    return float(np.median(finite)) if finite else None


def _correlation_and_slope(observed: np.ndarray, predicted: np.ndarray) -> tuple[float, float]:
    if len(observed) < 2 or np.std(observed) == 0 or np.std(predicted) == 0:
        return float("nan"), float("nan")
    return float(np.corrcoef(observed, predicted)[0, 1]), float(np.polyfit(observed, predicted, 1)[0])


def pooled_correlation(observed: list[np.ndarray], predicted: list[np.ndarray]) -> dict:
    """Correlation and slope of predicted against observed changes, pooled over drives."""
    obs, pred = np.concatenate(observed), np.concatenate(predicted)
    correlation, slope = _correlation_and_slope(obs, pred)
    return {"correlation": correlation, "slope": slope, "values": int(obs.size)}


def _barrier_figures(
    lead_true: list[float],
    lead_pred: list[float],
    correlations: list[float],
    slopes: list[float],
    ahead_observed: dict[int, list[float]],
    ahead_predicted: dict[int, list[float]],
) -> dict:
    """The iDBF half of the report: B below zero before contact, the Lie derivative, B changes ahead."""
    out: dict = {}
    for name, lead in (("real", np.array(lead_true)), ("predicted", np.array(lead_pred))):
        reached = ~np.isnan(lead)
        out[f"b_below_zero_before_contact_{name}"] = {
            "fraction_of_drives": float(reached.mean()),
            "median_steps_before_contact": float(np.nanmedian(lead)) if reached.any() else None,
        }
    out["lie_derivative_vs_observed"] = {
        "correlation_median": float(np.median(correlations)) if correlations else None,
        "slope_median": float(np.median(slopes)) if slopes else None,
    }
    out["ahead"] = {}
    for n in AHEAD:
        correlation, slope = _correlation_and_slope(np.array(ahead_observed[n]), np.array(ahead_predicted[n]))
        out["ahead"][str(n)] = {
            "correlation": correlation,
            "slope": slope,
            "pairs": len(ahead_observed[n]),
        }
    return out


@torch.no_grad()
def prediction_check(
    policy,
    repo_id: str,
    root: str | Path,
    env_name: str,
    *,
    drives: int = 60,
    horizon: int = 40,
    seed: int = 0,
    holdout_fraction: float = 1.0,
    max_episodes: int = 40,
    warmup: int = 0,
    env_options: dict | None = None,
    memory_frames: int = 0,
) -> dict:
    """The gate's numbers for an ``IDBFPolicy`` or a ``LatentWorldModelPolicy`` on the held-out episodes
    at ``root`` (see the module doc).

    Starts are states of the last ``max_episodes`` held-out episodes (``split_episodes``; 1.0: a
    separately collected test set), at least ``warmup`` frames into their episode. ``env_options``: the
    simulator's keyword arguments (``eval-model`` passes the ones recorded with the dataset).
    ``memory_frames``: encode every sequence as a filter with that latent memory does
    (``FiniteMemoryTracker``); 0: the unbounded recursion. Returns a JSON-able dict; ``gate["passed"]``
    says whether it holds.
    """
    if warmup < 0:
        raise ValueError(f"warmup must be >= 0 frames, got {warmup}")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    policy.eval()
    has_barrier = hasattr(policy, "barrier")
    judge, spec = get_judge(env_name, **(env_options or {})), get_env_spec(env_name)
    env, dt = judge.env, float(policy.config.dt)
    world_model = policy.model

    def encode(images: torch.Tensor, actions: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
        """(1, L, ...) sequences -> (1, L, d) latents, as the filter's tracker holds them."""
        if not memory_frames:
            return world_model.encode_sequence(images, actions, states)
        return track_sequence(world_model, images[0], actions[0], states[0], memory_frames)[None]

    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    total = LeRobotDatasetMetadata(repo_id, root=root).total_episodes
    held_out = split_episodes(total, holdout_fraction).held_out[-max_episodes:]
    episodes = [e for e in load_episodes(repo_id, root, held_out) if len(e.states) > warmup]
    if not episodes:
        raise ValueError(f"no held-out episode is longer than the warm-up of {warmup} frames")
    starts = [(e, i) for e in episodes for i in range(warmup, len(e.states))]

    lead_true, lead_pred, correlations, slopes, velocity_correlations = [], [], [], [], []
    velocity_through_contact: list[float] = []  # the same tests with the step into the wall
    lie_through_contact: list[float] = []
    ahead_observed: dict[int, list[float]] = {n: [] for n in AHEAD}
    ahead_predicted: dict[int, list[float]] = {n: [] for n in AHEAD}
    latent_ahead_observed: dict[int, list[np.ndarray]] = {n: [] for n in AHEAD}
    latent_ahead_predicted: dict[int, list[np.ndarray]] = {n: [] for n in AHEAD}
    probe_latents, probe_targets, probe_drive = [], [], []
    tries = 0
    while len(velocity_correlations) < drives and tries < 50 * drives:
        tries += 1
        episode, start = starts[rng.integers(len(starts))]
        env.reset(options={"state": episode.states[start].numpy()})
        action = rng.uniform(spec.action_low, spec.action_high)
        frames, targets, states = [env.render()], [judge.probe_targets()], [judge.observed_state()]
        hit = False
        for _ in range(horizon):
            hit = judge.is_contact(env.advance(action))
            frames.append(env.render())
            targets.append(judge.probe_targets())
            states.append(judge.observed_state())
            if hit:
                break
        if not hit or len(frames) < 6:  # no wall, or already at one: not a drive into a wall
            continue
        images = images_to_tensor(np.stack(frames))[None]
        u = torch.tensor(action, dtype=torch.float32).expand(1, len(frames), len(action))
        history_images = episode.images[start - warmup : start].to(images.dtype)[None]
        history_actions = episode.actions[start - warmup : start].to(u.dtype)[None]
        history_states = episode.states[start - warmup : start].to(u.dtype)[None]
        drive_states = torch.from_numpy(np.stack(states))[None].to(u.dtype)
        x_true = encode(
            torch.cat([history_images, images], dim=1),
            torch.cat([history_actions, u], dim=1),
            torch.cat([history_states, drive_states], dim=1),
        )[0, warmup:]  # (L, d), the drive's frames only
        velocity = world_model.ensemble_velocity(x_true[:-1], u[0, 1:, None])[0][:, 0]  # (L - 1, d)
        velocity_correlation, through_contact = latent_velocity_correlation(
            x_true.numpy(), velocity.numpy(), dt
        )
        velocity_through_contact.append(through_contact)
        probe_latents.append(x_true.numpy())
        probe_targets.append(np.array([[t[k] for k in sorted(t)] for t in targets]))
        probe_drive.append(np.full(len(frames), len(velocity_correlations)))
        velocity_correlations.append(velocity_correlation)
        ahead_latents = {}  # n -> x_pred n steps ahead of each x_true_k under the drive's action
        for n in AHEAD:  # windows that end before the contact frame
            if len(frames) > n + 1:
                origins = x_true[: -n - 1]
                ahead_latents[n] = world_model.predict(origins, u[0, 0].expand(len(origins), n, u.shape[-1]))[
                    :, -1
                ]
                latent_ahead_observed[n].append((x_true[n:-1] - origins).flatten().numpy())
                latent_ahead_predicted[n].append((ahead_latents[n] - origins).flatten().numpy())
        if not has_barrier:
            continue
        x_pred = world_model.predict(x_true[:1], u[:, :-1])[0]  # (L, d), index 0 = x_true_0
        b_true, b_pred = policy.barrier(x_true).numpy(), policy.barrier(x_pred).numpy()
        _, lie_f, lie_g = evaluate_lie_derivatives(policy, x_true[:-1])
        predicted_rate = barrier_derivative(lie_f, lie_g, u[0, 1:]).numpy()
        for n, ahead in ahead_latents.items():  # B change n steps ahead: observed vs predicted
            ahead_observed[n] += (b_true[n:-1] - b_true[: -n - 1]).tolist()
            ahead_predicted[n] += (policy.barrier(ahead).numpy() - b_true[: -n - 1]).tolist()
        observed_rate = np.diff(b_true) / dt
        lead_true.append(_steps_before_contact(b_true, len(frames) - 1))
        lead_pred.append(_steps_before_contact(b_pred, len(frames) - 1))
        correlation, slope = _correlation_and_slope(observed_rate[:-1], predicted_rate[:-1])
        if not np.isnan(correlation):
            correlations.append(correlation)
            slopes.append(slope)
        lie_through_contact.append(_correlation_and_slope(observed_rate, predicted_rate)[0])

    if not velocity_correlations:
        raise RuntimeError(f"none of {tries} random drives from the held-out states reached a wall")
    report: dict = {
        "env": env_name,
        "checked": "idbf" if has_barrier else "world_model",
        "drives": len(velocity_correlations),
        "tries": tries,
        "horizon_steps": horizon,
        "warmup_frames": warmup,
        "memory_frames": memory_frames,
        "env_options": dict(env_options or {}),
        "dt": dt,
        "seed": seed,
    }
    finite = [c for c in velocity_correlations if not np.isnan(c)]
    report["latent_velocity_vs_observed"] = {
        "correlation_median": float(np.median(finite)) if finite else None,
        "correlation_median_through_contact": _nan_median(velocity_through_contact),
    }
    report["latent_ahead"] = {  # diagnostic, not the gate: the same test over n steps instead of one dt
        str(n): pooled_correlation(latent_ahead_observed[n], latent_ahead_predicted[n])
        for n in AHEAD
        if latent_ahead_observed[n]
    }
    if has_barrier:
        report.update(
            _barrier_figures(lead_true, lead_pred, correlations, slopes, ahead_observed, ahead_predicted)
        )
        report["lie_derivative_vs_observed"]["correlation_median_through_contact"] = _nan_median(
            lie_through_contact
        )
    drive_of_row = np.concatenate(probe_drive)
    fit = drive_of_row % 2 == 0  # even drives fit, odd drives score
    names = sorted(judge.probe_targets())
    r2 = (
        linear_probe_r2(np.concatenate(probe_latents), np.concatenate(probe_targets), fit)
        if fit.any() and (~fit).any()
        else np.full(len(names), np.nan)
    )
    report["probe_r2"] = {name: float(value) for name, value in zip(names, r2, strict=True)}
    if fit.any() and (~fit).any():  # diagnostic, not the gate: is the quantity there, if not linearly?
        quadratic = linear_probe_r2(
            quadratic_features(np.concatenate(probe_latents)), np.concatenate(probe_targets), fit
        )
        report["probe_r2_quadratic"] = {name: float(v) for name, v in zip(names, quadratic, strict=True)}
    shortest = min(len(e.states) for e in episodes)
    drift = None
    if shortest >= 12:
        drift = latent_drift(
            np.stack(
                [
                    encode(e.images[None, :shortest], e.actions[None, :shortest], e.states[None, :shortest])[
                        0
                    ].numpy()
                    for e in episodes[:20]
                ]
            )
        )
    report["latent_drift"] = {"episode_frames": shortest, "shift_std": drift}
    lie = report["lie_derivative_vs_observed" if has_barrier else "latent_velocity_vs_observed"][
        "correlation_median"
    ]
    report["gate"] = {
        **GATE,
        "passed": bool(
            lie is not None
            and lie >= GATE["lie_correlation_min"]
            and all(v >= GATE["probe_r2_min"] for v in report["probe_r2"].values())
            and (drift is None or drift <= GATE["latent_drift_max"])
        ),
    }
    return report
