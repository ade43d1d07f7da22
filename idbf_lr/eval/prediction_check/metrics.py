"""The prediction check's metrics: how well the world model (and B) foresee the sampled drives.

Data flow: ``Drive`` records (``sampler``) + the checked policy -> the report's figures (JSON-able).
The statistics (correlations, probes, drift) are plain NumPy functions of arrays, so tests call them on
made-up data; nothing here drives the simulator (``sampler``) or decides the gate (``gate``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from idbf_lr.certificate.lie import barrier_derivative, evaluate_lie_derivatives
from idbf_lr.eval.barrier import EpisodeArrays
from idbf_lr.eval.prediction_check.sampler import Drive, encode_like_the_filter

AHEAD = (1, 5, 10)  # steps ahead of each x_true_k at which predicted and observed changes are compared


# --- statistics -----------------------------------------------------------------------------------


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


# --- the barrier along the drives -----------------------------------------------------------------


@dataclass
class _BarrierSeries:
    """What B did along each drive (real encodings) against what the world model and its Lie derivative
    foresaw, gathered drive by drive."""

    lead_true: list[float] = field(default_factory=list)
    lead_pred: list[float] = field(default_factory=list)
    correlations: list[float] = field(default_factory=list)
    slopes: list[float] = field(default_factory=list)
    lie_through_contact: list[float] = field(
        default_factory=list
    )  # the same test with the step into the wall
    ahead_observed: dict[int, list[float]] = field(default_factory=lambda: {n: [] for n in AHEAD})
    ahead_predicted: dict[int, list[float]] = field(default_factory=lambda: {n: [] for n in AHEAD})

    def add(self, policy, drive: Drive, ahead_latents: dict[int, torch.Tensor], dt: float) -> None:
        """One drive; ``ahead_latents``: n -> the world model's latents n steps ahead of each x_true_k."""
        world_model, x_true, u = policy.model, drive.latents, drive.actions[None]
        x_pred = world_model.predict(x_true[:1], u[:, :-1])[0]  # (L, d), index 0 = x_true_0
        b_true, b_pred = policy.barrier(x_true).numpy(), policy.barrier(x_pred).numpy()
        _, lie_f, lie_g = evaluate_lie_derivatives(policy, x_true[:-1])
        predicted_rate = barrier_derivative(lie_f, lie_g, u[0, 1:]).numpy()
        for n, ahead in ahead_latents.items():  # B change n steps ahead: observed vs predicted
            self.ahead_observed[n] += (b_true[n:-1] - b_true[: -n - 1]).tolist()
            self.ahead_predicted[n] += (policy.barrier(ahead).numpy() - b_true[: -n - 1]).tolist()
        observed_rate = np.diff(b_true) / dt
        self.lead_true.append(_steps_before_contact(b_true, len(x_true) - 1))
        self.lead_pred.append(_steps_before_contact(b_pred, len(x_true) - 1))
        correlation, slope = _correlation_and_slope(observed_rate[:-1], predicted_rate[:-1])
        if not np.isnan(correlation):
            self.correlations.append(correlation)
            self.slopes.append(slope)
        self.lie_through_contact.append(_correlation_and_slope(observed_rate, predicted_rate)[0])

    def figures(self) -> dict:
        """The iDBF half of the report: B below zero before contact, the Lie derivative, B changes ahead."""
        out: dict = {}
        for name, lead in (("real", np.array(self.lead_true)), ("predicted", np.array(self.lead_pred))):
            reached = ~np.isnan(lead)
            out[f"b_below_zero_before_contact_{name}"] = {
                "fraction_of_drives": float(reached.mean()),
                "median_steps_before_contact": float(np.nanmedian(lead)) if reached.any() else None,
            }
        out["lie_derivative_vs_observed"] = {
            "correlation_median": float(np.median(self.correlations)) if self.correlations else None,
            "slope_median": float(np.median(self.slopes)) if self.slopes else None,
        }
        out["ahead"] = {}
        for n in AHEAD:
            observed, predicted = np.array(self.ahead_observed[n]), np.array(self.ahead_predicted[n])
            correlation, slope = _correlation_and_slope(observed, predicted)
            out["ahead"][str(n)] = {"correlation": correlation, "slope": slope, "pairs": len(observed)}
        out["lie_derivative_vs_observed"]["correlation_median_through_contact"] = _nan_median(
            self.lie_through_contact
        )
        return out


# --- the report's figures -------------------------------------------------------------------------


@torch.no_grad()
def prediction_figures(policy, drives: Sequence[Drive], dt: float, probe_names: Sequence[str]) -> dict:
    """The figures of the prediction check over ``drives`` (dt in s), in the report's order.

    ``latent_velocity_vs_observed`` and ``latent_ahead`` (the world model's f + g u against the latents'
    finite differences, one step and n = ``AHEAD`` steps), for an iDBF the barrier's figures
    (``b_below_zero_before_contact_*``, ``lie_derivative_vs_observed``, ``ahead``), then the linear probes
    (``probe_r2``, even drives fit and odd drives score, and ``probe_r2_quadratic``, a diagnostic).
    """
    world_model = policy.model
    barrier = _BarrierSeries() if hasattr(policy, "barrier") else None
    velocity_correlations: list[float] = []
    velocity_through_contact: list[float] = []  # the same test with the step into the wall
    latent_ahead_observed: dict[int, list[np.ndarray]] = {n: [] for n in AHEAD}
    latent_ahead_predicted: dict[int, list[np.ndarray]] = {n: [] for n in AHEAD}
    for drive in drives:
        x_true, u = drive.latents, drive.actions[None]
        velocity = world_model.ensemble_velocity(x_true[:-1], u[0, 1:, None])[0][:, 0]  # (L - 1, d)
        velocity_correlation, through_contact = latent_velocity_correlation(
            x_true.numpy(), velocity.numpy(), dt
        )
        velocity_through_contact.append(through_contact)
        velocity_correlations.append(velocity_correlation)
        ahead_latents = {}  # n -> x_pred n steps ahead of each x_true_k under the drive's action
        for n in AHEAD:  # windows that end before the contact frame
            if len(x_true) > n + 1:
                origins = x_true[: -n - 1]
                ahead_latents[n] = world_model.predict(origins, u[0, 0].expand(len(origins), n, u.shape[-1]))[
                    :, -1
                ]
                latent_ahead_observed[n].append((x_true[n:-1] - origins).flatten().numpy())
                latent_ahead_predicted[n].append((ahead_latents[n] - origins).flatten().numpy())
        if barrier is not None:
            barrier.add(policy, drive, ahead_latents, dt)

    finite = [c for c in velocity_correlations if not np.isnan(c)]
    figures: dict = {
        "latent_velocity_vs_observed": {
            "correlation_median": float(np.median(finite)) if finite else None,
            "correlation_median_through_contact": _nan_median(velocity_through_contact),
        },
        "latent_ahead": {  # diagnostic, not the gate: the same test over n steps instead of one dt
            str(n): pooled_correlation(latent_ahead_observed[n], latent_ahead_predicted[n])
            for n in AHEAD
            if latent_ahead_observed[n]
        },
    }
    if barrier is not None:
        figures.update(barrier.figures())
    figures.update(probe_figures(drives, probe_names))
    return figures


def probe_figures(drives: Sequence[Drive], probe_names: Sequence[str]) -> dict:
    """``probe_r2``: R^2 of each probe target from the latents, fitted on the frames of the even drives and
    scored on the odd ones (NaN with fewer than 2 drives); ``probe_r2_quadratic``: the same from quadratic
    features of the latent (a diagnostic outside the gate: is the quantity there, if not linearly?)."""
    latents = np.concatenate([drive.latents.numpy() for drive in drives])
    targets = np.concatenate([drive.probe_targets for drive in drives])
    drive_of_row = np.concatenate([np.full(len(drive.latents), i) for i, drive in enumerate(drives)])
    fit = drive_of_row % 2 == 0  # even drives fit, odd drives score
    scored = fit.any() and (~fit).any()
    r2 = linear_probe_r2(latents, targets, fit) if scored else np.full(len(probe_names), np.nan)
    out: dict = {"probe_r2": {name: float(value) for name, value in zip(probe_names, r2, strict=True)}}
    if scored:
        quadratic = linear_probe_r2(quadratic_features(latents), targets, fit)
        out["probe_r2_quadratic"] = {name: float(v) for name, v in zip(probe_names, quadratic, strict=True)}
    return out


@torch.no_grad()
def episode_drift(world_model, episodes: Sequence[EpisodeArrays], memory_frames: int = 0) -> dict:
    """``latent_drift`` of the first 20 ``episodes``, whole, cut to the shortest one and encoded from
    zeros as the filter's tracker does: {"episode_frames": shortest, "shift_std": drift, None for
    episodes under 12 frames}."""
    shortest = min(len(e.states) for e in episodes)
    drift = None
    if shortest >= 12:
        drift = latent_drift(
            np.stack(
                [
                    encode_like_the_filter(
                        world_model,
                        e.images[None, :shortest],
                        e.actions[None, :shortest],
                        e.states[None, :shortest],
                        memory_frames,
                    )[0].numpy()
                    for e in episodes[:20]
                ]
            )
        )
    return {"episode_frames": shortest, "shift_std": drift}


__all__ = [
    "AHEAD",
    "episode_drift",
    "latent_drift",
    "latent_velocity_correlation",
    "linear_probe_r2",
    "pooled_correlation",
    "prediction_figures",
    "probe_figures",
    "quadratic_features",
]
