"""A trust report that needs no simulator: did each trained stage learn more than a trivial baseline, and does
the barrier separate held-out data from the states the world model says lie off it?

Data flow: checkpoint + LeRobotDataset (held-out episodes) -> ``TrustReport``, printed by ``idbf-lr check``
and at the end of every ``idbf-lr train`` stage and saved as ``trust_report.json`` in the checkpoint folder,
where ``idbf-lr wrap`` reads it. It uses no simulator, no privileged geometry and no collision labels, so it
runs on any user's dataset; nothing here trains or changes a checkpoint.

Checks, each with its pass threshold (``THRESHOLDS``):

- world model (a ``latent_world_model``, or the one inside an ``idbf``): the autoencoder against the mean
  frame, the latent prediction against a constant latent, and (when the dataset has ``observation.state``)
  how much of the state a quadratic read-out of the latent recovers;
- BC density: held-out NLL against one Gaussian fit to the training actions;
- barrier (an ``idbf``): held-out episodes are encoded as the filter would (its memory, after its settle
  steps); off-data samples are latents the world model reaches from them under random actions held for a
  while whose distance to the data's latents (nearest neighbours, each coordinate in units of the world
  model's held-out prediction error on it) exceeds what held-out data shows (one random action from the sampler's box `candidate_box`, held for up to 8 contrastive horizons; B where each of these
  trajectories first leaves the data is what ``idbf_lr.eval.margin`` calibrates b0 from). Checked: the ROC AUC of B separating the two, the share of data below the margin b0, and the
  prediction gate on held-out data (the change of B the world model predicts over ``T_pred`` steps against
  the change along the data), and, where the checkpoint's BC density is at hand, how many off-data samples its
  own training sampler makes at held-out frames (``idbf_lr.eval.training_negatives``). Advisory: holes (B high again far off the data) and whether a stop, the default
  fallback, held from held-out latents ends off the data (``stop_leaves_data``).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from idbf_lr.eval.margin import CALIBRATION_STARTS
from idbf_lr.eval.training_negatives import sampler_unavailable, training_negatives, training_negatives_line
from idbf_lr.policies.checks import TRUST_REPORT_FILE as REPORT_FILE

REPORT_STARTS = 2000  # held-out latents the report propagates off the data
RECOVERY_LOOKAHEADS = 2  # the doomed-point test's recovery, in barrier look-aheads (contrastive_steps)
MIN_OFF_DATA_RADIUS = 1e-12  # in units of the world model's prediction error

# name -> (comparison, threshold, what the figure is). A check passes when ``value <comparison> threshold``.
THRESHOLDS: dict[str, tuple[str, float, str]] = {
    "autoencoder_vs_mean_frame": (
        "<=",
        0.5,
        "held-out image MSE of the autoencoder / of the dataset's mean frame",
    ),
    "prediction_vs_constant_latent": (
        "<=",
        0.8,
        "latent error T_pred steps ahead / the error of a latent that stays constant",
    ),
    "state_readout_r2": (">=", 0.5, "R^2 of observation.state from a quadratic read-out of the latent"),
    "bc_nll_gain_vs_gaussian": (">=", 0.0, "held-out NLL of one Gaussian minus the BC density's (nats)"),
    "off_data_samples": (">=", 100, "propagated samples the world model takes off the data"),
    "training_negatives": (
        ">=",
        0.01,
        "share of candidate actions the barrier's own training sampler (its BC density, threshold and rank) "
        "turns into off-data samples at held-out frames; near 0 the barrier learned nothing of what lies off "
        "the data",
    ),
    "barrier_separation_auc": (">=", 0.9, "ROC AUC of B: held-out data above off-data samples"),
    "data_below_margin": (
        "<=",
        0.5,
        "share of settled held-out frames with B < b0 (above it the filter pushes the robot off its data)",
    ),
    "barrier_prediction_corr": (
        ">=",
        0.5,
        "correlation of the predicted and the observed change of B over T_pred steps, held-out data",
    ),
    "barrier_holes_off_data": (
        "<=",
        0.01,
        "share of the world model's latents more than 2 off-data radii from the data (random actions held) "
        "with B >= b0: where B rises again off the data",
    ),
    "seed_rank_correlation": (
        ">=",
        0.8,
        "Spearman correlation of B with a second training seed's barrier on the same settled held-out frames",
    ),
    "seed_decision_disagreement": (
        "<=",
        0.1,
        "share of those frames where one barrier has B >= b0 and the other not (each at its own b0)",
    ),
    "seed_verdicts_differ": (
        "<=",
        0,
        "checks of this report whose verdict (pass or not) the second seed's own report does not share",
    ),
    "stop_leaves_data": (
        "<=",
        0.2,
        "share of held-out latents the world model takes off the data when the zero action (clipped into the "
        "action box: the fallback of a filter wrapped without --env) is held for 4 look-aheads",
    ),
    "demonstrations_unchanged": (
        ">=",
        0.9,
        "share of settled held-out frames at which the filter leaves the demonstrations' own recorded action "
        "as it is (UNCHANGED, or only clamped into the action box): about the share of its steps that a policy "
        "doing what the demonstrations do keeps",
    ),
    "closed_loop_exit_rate": (
        "<=",
        0.2,
        "share of imagined trajectories that leave the data under the filter against references that try to "
        "(box corners held, B's steepest descent, random walks; 4 look-aheads), beyond the imagination's own "
        "drift (its replays of the data's actions that leave)",
    ),
}


# Why the closed-loop check only warns: its verdict is not yet what the simulators say often enough.
CLOSED_LOOP_ADVISORY = (
    "its verdict agreed with the simulators on 26 of 30 filter variants of the shipped nav, driving and push "
    "checkpoints (11 of 13 held out) and on 16 of 19 models and fallbacks trained by the own-dataset commands "
    "(4 of the 5 trained after its last rule; it passed a nav barrier trained with no off-data samples), "
    "under the 90 % asked (docs/RESULTS.md), so it warns"
)


# Why the stop check only warns: it says what the default fallback does, not whether the barrier is sound.
STOP_ADVISORY = (
    "where the fallback holds the robot off the data it stays there (a car at rest where the demonstrations "
    "never stood): choose another fallback, e.g. wrap --fallback data (docs/filtering.md#fallbacks)"
)
STOP_STARTS = 512  # held-out latents the stop is held from


# Why the demonstrations check only warns: a filter that changes many demonstrated actions may still be what
# the user wants (a margin chosen for safety); it says what the margin costs, not whether the barrier is sound.
UNCHANGED_ADVISORY = (
    "below it the margin costs a policy that imitates these demonstrations part of its task: a smaller b0 "
    "changes fewer steps and keeps less margin (docs/trust-report.md#what-the-filter-does-to-the-demonstrations)"
)


# Why the holes check only warns: a hole far off the data matters only where the system can get to.
HOLES_ADVISORY = "a state the filter never lets the system reach cannot pass through a hole"


@dataclass
class Check:
    """One figure against its threshold; ``value`` ``None`` or NaN fails (it could not be computed).

    An ``advisory`` check that fails is a warning (WARN): it is printed and saved but does not fail the
    report, because something else in the checkpoint covers what it asks (``world_model_checks``).
    """

    name: str
    value: float | None
    comparison: str
    threshold: float
    meaning: str
    advisory: bool = False

    @property
    def passed(self) -> bool:
        if self.value is None or not math.isfinite(self.value):
            return False
        return self.value <= self.threshold if self.comparison == "<=" else self.value >= self.threshold

    @property
    def verdict(self) -> str:
        """``PASS``, ``WARN`` (an advisory check that failed) or ``FAIL``."""
        return "PASS" if self.passed else "WARN" if self.advisory else "FAIL"

    def line(self) -> str:
        shown = "n/a" if self.value is None or not math.isfinite(self.value) else f"{self.value:.4g}"
        return (
            f"  {self.verdict}  {self.name:<31} {shown:>10}  "
            f"(pass {self.comparison} {self.threshold:g}: {self.meaning})"
        )


def closed_loop_line(loop: dict[str, Any]) -> str:
    """What the closed-loop check ran and found, in one line (``imagined_closed_loop``'s figures)."""
    head = (
        f"  closed loop in imagination: {loop['starts']} held-out starts x every reference x "
        f"{loop['horizon_steps']} steps"
    )
    judge = loop["judged_by"]
    if judge is None:
        return (
            f"{head}: inconclusive, in every imagination the unfiltered references stay on the data or the "
            "replays of the data's own actions leave it within one look-ahead"
        )
    part = loop[judge]
    steps = loop.get("judged_steps") or loop["horizon_steps"]  # saved before judged_steps: the whole horizon
    if steps < loop["horizon_steps"]:
        where = (
            f"judged in the {judge} imagination over its first {steps} steps (beyond them its replays of the "
            f"data's own actions drift off the data: {100 * part['replay_exit_rate']:.1f} % by step "
            f"{loop['horizon_steps']})"
        )
    else:
        where = f"judged in the {judge} imagination"
    replays = loop.get("replay_exit_rate", part["replay_exit_rate"])
    by_horizon = ""
    if len(part.get("by_horizon", ())) > 1:  # when they leave: the filter's exits come early, drift's late
        rows = ", ".join(
            f"{100 * row['exit_rate_filtered']:.0f} / {100 * row['replay_exit_rate']:.0f}"
            for row in part["by_horizon"]
        )
        by_horizon = f"; within 1, 2, ... look-aheads, filtered / replays leaving (%): {rows}"
    return (
        f"{head}, {where}: filtered {100 * loop.get('exit_rate_filtered', part['exit_rate_filtered']):.1f} % "
        f"leave the data (unfiltered {100 * loop.get('exit_rate_unfiltered', part['exit_rate_unfiltered']):.1f}"
        f" %), the replays of the data's own actions {100 * replays:.1f} %; worst reference "
        f"{part['worst_reference']} {100 * part['worst_exit_rate_filtered']:.1f} %{by_horizon}; verdict "
        f"{loop['verdict']}"
    )


def make_check(name: str, value: float | None, advisory_because: str | None = None) -> Check:
    """The check ``name`` of ``THRESHOLDS`` on ``value``; advisory (a warning) when ``advisory_because``
    says why, which is appended to its meaning."""
    comparison, threshold, meaning = THRESHOLDS[name]
    if advisory_because:
        meaning = f"{meaning}; advisory: {advisory_because}"
    value = None if value is None else float(value)
    return Check(name, value, comparison, threshold, meaning, advisory=bool(advisory_because))


@dataclass
class TrustReport:
    """The checks of one checkpoint on held-out episodes, and the figures behind them."""

    policy_type: str
    checkpoint: str
    dataset: str
    checks: list[Check]
    figures: dict[str, Any] = field(default_factory=dict)
    # With ``calibrate``: the ``DemonstrationBank`` of the held-out episodes (the "data" fallback's), which
    # ``idbf-lr check --calibrate`` writes into its calibrated copy; not part of the saved report.
    demonstration_bank: Any = field(default=None, repr=False)

    @property
    def passed(self) -> bool:
        """True when every check that is not advisory passes."""
        return not self.failures

    @property
    def failures(self) -> list[Check]:
        return [check for check in self.checks if not check.passed and not check.advisory]

    @property
    def warnings(self) -> list[Check]:
        """Advisory checks that failed."""
        return [check for check in self.checks if not check.passed and check.advisory]

    def summary(self) -> str:
        """One line: PASSED (with any warnings), or FAILED with each failing figure and its threshold."""
        if self.passed:
            head = f"trust report PASSED: {self.policy_type} {self.checkpoint} ({len(self.checks)} checks)"
            if not self.warnings:
                return head
            return f"{head}, warnings: {_figures_line(self.warnings)}"
        return f"trust report FAILED: {self.policy_type} {self.checkpoint}: {_figures_line(self.failures)}"

    def text(self) -> str:
        """The whole report as a few lines of text."""
        episodes = self.figures.get("heldout_episodes")
        head = f"trust report: {self.policy_type} {self.checkpoint} on {self.dataset}"
        if episodes is not None:
            head += f" ({episodes} held-out episodes)"
        lines = [head, *(check.line() for check in self.checks)]
        negatives = self.figures.get("barrier", {}).get("training_negatives")
        if negatives is not None:
            lines.append(training_negatives_line(negatives))
        along = self.figures.get("barrier", {}).get("barrier_by_distance")
        if along:
            lines.append(barrier_by_distance_line(along))
        loop = self.figures.get("barrier", {}).get("imagined_loop")
        if loop is not None:
            lines.append(closed_loop_line(loop))
        against = self.figures.get("seed_agreement")
        if against is not None:
            from idbf_lr.eval.seed_agreement import seed_line

            lines.append(seed_line(against, against["against"]))
        return "\n".join([*lines, self.summary()])

    def to_dict(self) -> dict[str, Any]:
        return {
            "passed": self.passed,
            "summary": self.summary(),
            "policy_type": self.policy_type,
            "checkpoint": self.checkpoint,
            "dataset": self.dataset,
            "checks": [{**asdict(c), "passed": c.passed} for c in self.checks],
            "figures": self.figures,
        }

    def save(self, folder: str | Path) -> Path:
        """Write ``trust_report.json`` into ``folder`` (atomically) and return its path."""
        path = Path(folder) / REPORT_FILE
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2, default=float) + "\n")
        tmp.replace(path)
        return path


def _figures_line(checks: list[Check]) -> str:
    return "; ".join(
        f"{c.name} {'n/a' if c.value is None else f'{c.value:.3g}'} (pass {c.comparison} {c.threshold:g})"
        for c in checks
    )


def world_model_checks(
    figures: dict[str, float], state_in_latent: tuple[str, tuple[int, ...]] | None = None
) -> list[Check]:
    """Checks on ``idbf_lr.eval.model_report.evaluate_world_model``'s figures.

    ``state_in_latent``: ``(state key, entries)`` when the world model's latent holds those entries of the
    measured state as coordinates (``proprio_in_latent``). The autoencoder check is then advisory: a decoder
    that draws only the mean frame means the camera adds nothing learned, but the barrier still sees the
    measured state (the warning says so), where without it the latent would hold nothing at all.
    """
    carried = None
    if state_in_latent is not None:
        key, entries = state_in_latent
        carried = (
            f"the latent carries {key}{list(entries)} as coordinates; failing, the camera adds nothing "
            "learned and the barrier sees that state alone"
        )
    checks = [
        make_check(
            "autoencoder_vs_mean_frame",
            figures["ae_image_mse"] / max(figures["mean_frame_image_mse"], 1e-12),
            advisory_because=carried,
        ),
        make_check("prediction_vs_constant_latent", figures["latent_error_ratio"]),
    ]
    if "state_readout_r2" in figures:
        checks.append(make_check("state_readout_r2", figures["state_readout_r2"]))
    return checks


def bc_density_checks(figures: dict[str, float]) -> list[Check]:
    """Checks on ``idbf_lr.eval.model_report.evaluate_bc_density``'s figures."""
    return [make_check("bc_nll_gain_vs_gaussian", figures["nll_gain_vs_gaussian"])]


def prediction_residual_scale(residuals: np.ndarray) -> np.ndarray:
    """``(d,)`` the length of each latent coordinate in the off-data test: the RMS of the world model's
    ``T_pred``-step prediction error on it over held-out data (``residuals``, ``(N, d)``, predicted minus
    encoded latent).

    A latent is then off the data when it is farther from the data's latents than the world model can tell
    apart: a coordinate it predicts well (a measured state carried in the latent) weighs much, one that
    varies per episode in ways the model cannot follow (a camera feature of one scene's layout) little, and
    the test no longer depends on how each coordinate happens to be scaled."""
    return np.sqrt(np.mean(np.square(residuals), axis=0)) + 1e-6


def _knn_distance(query: np.ndarray, reference: np.ndarray, k: int = 5) -> np.ndarray:
    """``(N,)`` distance from each query row to its ``k``-th nearest reference row."""
    reference_t = torch.from_numpy(reference)
    out = []
    for start in range(0, len(query), 2048):
        distances = torch.cdist(torch.from_numpy(query[start : start + 2048]), reference_t)
        out.append(distances.topk(min(k, reference.shape[0]), largest=False).values[:, -1])
    return torch.cat(out).numpy()


def latent_distance(x: torch.Tensor, reference: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``(N,)`` scaled nearest-neighbour distance of latents ``x (N, d)`` to the reference latents;
    ``inf`` for a non-finite latent."""
    finite = torch.isfinite(x).all(dim=1)
    distance = np.full(len(x), np.inf)
    if bool(finite.any()):
        distance[finite.numpy()] = _knn_distance(x[finite].double().numpy() / scale, reference / scale)
    return distance


@torch.no_grad()
def doomed_barriers(
    policy,
    trajectory: torch.Tensor,
    exit_steps: np.ndarray,
    rows: np.ndarray,
    off_data,
    lead_steps: tuple[int, ...] = tuple(range(0, 41, 4)),
) -> tuple[np.ndarray, np.ndarray]:
    """B at points the world model cannot bring back: on trajectories that leave the data, the points
    ``lead_steps`` before their exit from which even the action that raises B fastest (each step the box
    corner that maximises ``dB/dx g u``, for ``RECOVERY_LOOKAHEADS`` x ``contrastive_steps`` steps) still
    leaves the data. Longer than the look-ahead within which exits count: a recovery that only delays the
    exit past that horizon is none (a car at speed turns away slowly).

    Args:
        policy: an ``IDBFPolicy``.
        trajectory: ``(N, T + 1, d)`` the world model's trajectories.
        exit_steps, rows: the step at which each leaving trajectory first leaves the data, and its row.
        off_data: ``latents (M, d) -> (M,) bool``, outside the data.

    Returns:
        ``(K,)`` B of the doomed points and ``(K,)`` the row of the trajectory each lies on (both empty when
        none is doomed).
    """
    from idbf_lr.certificate.lie import evaluate_lie_derivatives

    points, point_rows = [], []
    for lead in lead_steps:
        steps = exit_steps - lead
        usable = steps >= 0
        points.append(trajectory[torch.from_numpy(rows[usable]), torch.from_numpy(steps[usable])])
        point_rows.append(rows[usable])
    x = torch.cat(points) if points else trajectory[:0, 0]
    if len(x) == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64)
    on_row = np.concatenate(point_rows)
    b_start = policy.barrier(x).double().numpy()
    low, high = (torch.tensor(b, dtype=x.dtype) for b in policy.action_box)
    left = np.zeros(len(x), dtype=bool)
    for _ in range(RECOVERY_LOOKAHEADS * max(1, int(policy.config.contrastive_steps))):
        _, _, lie_g = evaluate_lie_derivatives(policy, x)
        best = torch.where(lie_g > 0, high, low).to(x.dtype)
        x = policy.model.predict(x, best[:, None, :])[:, -1]
        left |= off_data(x)
    doomed = left & np.isfinite(b_start)
    return b_start[doomed], on_row[doomed]


@torch.no_grad()
def barrier_figures(
    policy,
    episodes: list,
    seed: int = 0,
    max_starts: int = 2000,
    make_filter=None,
    loop_config=None,
) -> dict[str, Any]:
    """B on held-out data and on propagated off-data samples, the held-out prediction of B's change and,
    with ``action_filter``, the filter's imagined closed loop (``idbf_lr.eval.imagined_loop``).

    Args:
        policy: an ``IDBFPolicy`` (``LatentBarrierModel`` with a world model ``policy.model``).
        episodes: held-out ``EpisodeArrays`` (two or more: even ones are the data's reference latents,
            odd ones are scored).
        seed: of the starts and random actions.
        max_starts: data latents (drawn with replacement) propagated under random actions.
        make_filter: builds the ``IDBFQPFilter`` to run in imagination (``None``: no closed-loop figures).
        loop_config: the imagined loop's ``ImaginedLoopConfig`` (``None``: its defaults).
    """
    from idbf_lr.eval.barrier import quantiles, roc_auc
    from idbf_lr.filters.latent import track_sequence

    if len(episodes) < 2:
        raise ValueError(
            f"the barrier's trust report needs at least 2 held-out episodes, got {len(episodes)}"
        )
    generator = torch.Generator().manual_seed(seed)
    memory, settle = int(policy.filter_memory_frames), int(policy.filter_settle_steps)
    proprio = bool(getattr(policy, "uses_proprio", False))
    latents = [
        track_sequence(policy, e.images, e.actions, e.states if proprio else None, memory) for e in episodes
    ]
    settled = [x[min(settle, len(x) - 1) :] for x in latents]
    # Held-out predictions T_pred steps ahead: their error sets the off-data test's lengths, and the change
    # of B they predict is the prediction gate.
    observed, predicted, residuals = [], [], []
    steps = int(policy.config.T_pred)
    for episode, x in zip(episodes[1::2], latents[1::2], strict=True):
        rows = torch.arange(min(settle, len(x) - 1), len(x) - steps)
        if len(rows) == 0:
            continue
        u = torch.stack([episode.actions[r : r + steps] for r in rows.tolist()]).to(x.dtype)
        ahead = policy.model.predict(x[rows], u)[:, -1]
        b_now = policy.barrier(x[rows])
        observed.append((policy.barrier(x[rows + steps]) - b_now).double().numpy())
        predicted.append((policy.barrier(ahead) - b_now).double().numpy())
        residuals.append((ahead - x[rows + steps]).double().numpy())
    if not residuals:
        raise ValueError(
            f"the held-out episodes are too short for the barrier's trust report: each needs more than "
            f"{settle + steps} frames (the filter's settle steps + T_pred)"
        )
    reference = torch.cat(settled[0::2]).double().numpy()
    scored = torch.cat(settled[1::2]).double().numpy()
    scale = prediction_residual_scale(np.concatenate(residuals))
    data_distance = _knn_distance(scored / scale, reference / scale)
    # floored: a world model whose latents do not move puts every held-out latent at distance 0
    radius = max(float(np.quantile(data_distance, 0.99)), MIN_OFF_DATA_RADIUS)

    all_latents = torch.cat(settled)
    starts = all_latents[torch.randint(len(all_latents), (max_starts,), generator=generator)]
    low, high = (torch.tensor(b, dtype=starts.dtype) for b in policy.config.candidate_box)
    base = max(1, int(policy.config.contrastive_steps))
    horizons = [base, 2 * base, 4 * base, 8 * base]
    # One random action per start, held: the straightest way off the data the sampler's box allows.
    draws = low + (high - low) * torch.rand(len(starts), 1, len(low), generator=generator)
    u_seq = draws.expand(-1, horizons[-1], -1)
    trajectory = policy.model.predict(starts, u_seq)  # (N, H + 1, d)
    n, steps_ahead = trajectory.shape[0], trajectory.shape[1]
    flat = trajectory.reshape(-1, trajectory.shape[-1])
    finite_rows = torch.isfinite(flat).all(dim=1)
    distance_all = latent_distance(
        flat, reference, scale
    )  # a non-finite latent is as far off the data as can be
    distance_all = distance_all.reshape(n, steps_ahead)
    finite = finite_rows.reshape(n, steps_ahead)[:, horizons].T.reshape(-1)  # (4 N,) in horizon order
    propagated = torch.cat([trajectory[:, h] for h in horizons])[finite]
    distance = distance_all[:, horizons].T.reshape(-1)[finite.numpy()]
    off = propagated[torch.from_numpy(distance > radius)]
    # Where each trajectory first leaves the data within the barrier's own look-ahead (``contrastive_steps``,
    # the horizon it was trained to separate at; farther on, open-loop imagination drifts): B there is the
    # level at which the system leaves.
    outside = distance_all > radius
    first = outside.argmax(axis=1)
    leaves = outside.any(axis=1) & (first > 0)
    leaves_soon = leaves & (first <= base)
    rows_soon = np.flatnonzero(leaves_soon)
    exits = trajectory[torch.from_numpy(rows_soon), torch.from_numpy(first[leaves_soon])]
    b_exit = policy.barrier(exits).double().numpy() if len(exits) else np.zeros(0)
    b_exit = np.where(np.isfinite(b_exit), b_exit, -np.inf)
    b_doomed, doomed_rows = doomed_barriers(
        policy,
        trajectory,
        first[leaves_soon],
        rows_soon,
        lambda x: latent_distance(x, reference, scale) > radius,
    )

    b0 = float(policy.filter_margin)
    b_along = policy.barrier(flat[finite_rows]).double().numpy() if bool(finite_rows.any()) else np.zeros(0)
    distance_along = distance_all.reshape(-1)[finite_rows.numpy()] / radius
    b_data = policy.barrier(torch.from_numpy(scored).to(all_latents.dtype)).double().numpy()
    b_off = policy.barrier(off).double().numpy() if len(off) else np.zeros(0)
    # Far off the data a barrier may overflow; the filter treats a non-finite B as untrustworthy (its
    # fallback), so it ranks below every finite value here.
    nonfinite_off = int((~np.isfinite(b_off)).sum())
    b_off = np.where(np.isfinite(b_off), b_off, -np.inf)

    test = OffDataTest(reference, scale, radius)
    stop_leaves = stop_leaves_data(policy, starts[:STOP_STARTS], test, horizons[2])
    imagined = None
    if make_filter is not None:
        imagined = closed_loop_figures(policy, episodes, latents, test, make_filter, loop_config)

    observed_all = np.concatenate(observed) if observed else np.zeros(0)
    predicted_all = np.concatenate(predicted) if predicted else np.zeros(0)
    if observed_all.size > 2 and observed_all.std() > 0 and predicted_all.std() > 0:
        correlation = float(np.corrcoef(observed_all, predicted_all)[0, 1])
    else:
        correlation = float("nan")
    return {
        "heldout_episodes": len(episodes),
        "memory_frames": memory,
        "settle_steps": settle,
        "b0": b0,
        "b_data": quantiles(b_data),
        "b_off_data": quantiles(b_off[np.isfinite(b_off)]),
        "off_data_samples": int(len(off)),
        "off_data_nonfinite_b": nonfinite_off,
        "propagated_samples": int(len(propagated)),
        "off_data_fraction_by_horizon": {str(h): float(outside[:, h].mean()) for h in horizons},
        "trajectories_leaving": float(leaves.mean()),
        "exits_within_horizon": int(leaves_soon.sum()),
        "b_exit": quantiles(b_exit[np.isfinite(b_exit)]),
        "b_doomed": quantiles(b_doomed),
        "doomed_trajectories": int(len(np.unique(doomed_rows))),
        "knn_radius": radius,
        "barrier_by_distance": barrier_by_distance(b_along, distance_along, b0),
        "separation_auc": roc_auc(b_data, b_off) if len(b_off) else float("nan"),
        "data_below_margin": float((b_data < b0).mean()),
        "off_data_above_margin": float((b_off >= b0).mean()) if len(b_off) else float("nan"),
        "prediction_corr": correlation,
        "stop_leaves_data": stop_leaves,
        "imagined_loop": imagined,
        "b_data_values": b_data,
        "b_off_data_values": b_off,
        "b_exit_values": b_exit,
        "b_doomed_values": b_doomed,
        "b_along_values": b_along,
        "distance_along_values": distance_along,
        "latents_values": latents,
        "off_data_test_values": test,
    }


DISTANCE_BINS = (0.0, 1.0, 2.0, 4.0, 8.0, math.inf)  # in off-data radii
HOLES_FROM = 2.0  # off-data radii: from here on B at or above b0 is a hole


def holes_off_data(rows: list[dict]) -> float:
    """The share of latents at least ``HOLES_FROM`` radii off the data with B >= b0, from
    ``barrier_by_distance``'s rows (NaN when the world model took none that far)."""
    far = [row for row in rows if row["from"] >= HOLES_FROM and row["latents"]]
    count = sum(row["latents"] for row in far)
    if not count:
        return float("nan")
    return sum(row["latents"] * row["share_above_margin"] for row in far) / count


def barrier_by_distance_line(rows: list[dict]) -> str:
    """``barrier_by_distance`` in one line of the report."""
    parts = []
    for row in rows:
        if not row["latents"]:
            continue
        span = f"{row['from']:g}+" if math.isinf(row["to"]) else f"{row['from']:g}-{row['to']:g}"
        parts.append(f"{span}: {row['median_b']:.3g} ({100 * row['share_above_margin']:.1f} % >= b0)")
    return "  B out of the data (median, by distance in off-data radii): " + "; ".join(parts)


def barrier_by_distance(barrier: np.ndarray, distance: np.ndarray, b0: float) -> list[dict]:
    """B along the world model's trajectories out of the data, by distance to it: ``barrier (N,)`` at latents
    ``distance (N,)`` off-data radii from the data; for each bin of ``DISTANCE_BINS`` the number of latents,
    the median B and the share at or above the margin ``b0``. A barrier without holes off the data falls bin
    after bin and leaves nothing above b0 far out."""
    rows = []
    for low, high in itertools.pairwise(DISTANCE_BINS):
        inside = (distance >= low) & (distance < high)
        values = barrier[inside]
        values = values[np.isfinite(values)]
        rows.append(
            {
                "from": low,
                "to": high,
                "latents": int(inside.sum()),
                "median_b": float(np.median(values)) if len(values) else float("nan"),
                "share_above_margin": float((values >= b0).mean()) if len(values) else float("nan"),
            }
        )
    return rows


@dataclass
class OffDataTest:
    """The report's off-data test: nearest-neighbour distance to ``reference (M, d)`` latents, each
    coordinate in units of ``scale (d,)`` (the world model's held-out prediction error), over ``radius``
    (its 99 % quantile on held-out data): above 1 is off the data."""

    reference: np.ndarray
    scale: np.ndarray
    radius: float

    def distance(self, x: torch.Tensor) -> np.ndarray:
        """``(N,)`` for ``x (N, d)``; ``inf`` for a latent that is not finite."""
        return latent_distance(x, self.reference, self.scale) / self.radius

    def gap(self, a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
        """``(N,)`` distance between ``a (N, d)`` and ``b (N, d)`` in the same units."""
        return np.linalg.norm((a - b).double().numpy() / self.scale, axis=1) / self.radius


@torch.no_grad()
def stop_leaves_data(policy, starts: torch.Tensor, test: OffDataTest, steps: int) -> float:
    """The share of latents ``starts (N, d)`` that the world model takes off the data (``test``) when the zero
    action, clipped into the checkpoint's action box (the fallback of a filter built without an env), is held
    for ``steps``: a stop that ends off the data is a fallback the robot does not come back from."""
    low, high = (torch.tensor(b, dtype=starts.dtype) for b in policy.action_box)
    stop = torch.clamp(torch.zeros_like(low), low, high)
    trajectory = policy.model.predict(starts, stop.expand(len(starts), steps, -1).contiguous())
    return float((test.distance(trajectory[:, -1]) > 1.0).mean())


@torch.no_grad()
def demonstrations_unchanged(action_filter, episodes: list, latents: list, settle: int) -> float:
    """The share of settled held-out frames at which ``action_filter`` (an ``IDBFQPFilter``) leaves the recorded
    action as it is (``UNCHANGED`` or ``CLAMPED``): its constraint, QP and fallback (``filter_latents``) at
    ``latents[e] (L_e, d)``, the tracker's latents along episode ``e``, against ``episodes[e].actions``."""
    from idbf_lr.filters.outcome import FilterStatus

    first = max(int(settle), 1)  # the first frame's latent saw no action yet
    x = torch.cat([lat[first:] for lat in latents])
    u = torch.cat([e.actions[first : len(lat)] for e, lat in zip(episodes, latents, strict=True)])
    if len(x) == 0:
        return float("nan")
    _, _, status = action_filter.filter_latents(x, u.to(x.dtype))
    kept = np.isin(status, [int(FilterStatus.UNCHANGED), int(FilterStatus.CLAMPED)])
    return float(kept.mean())


def closed_loop_figures(
    policy, episodes: list, latents: list, test: OffDataTest, make_filter, loop_config=None
):
    """The filter's imagined closed loop (``idbf_lr.eval.imagined_loop.imagined_closed_loop``) from the
    report's held-out latents, scored by its off-data test."""
    from idbf_lr.eval.imagined_loop import imagined_closed_loop

    return imagined_closed_loop(policy, make_filter, episodes, latents, test.distance, test.gap, loop_config)


BARRIER_CHECKS = (
    "off_data_samples",
    "barrier_separation_auc",
    "data_below_margin",
    "barrier_prediction_corr",
)


def barrier_checks(figures: dict[str, Any]) -> list[Check]:
    """Checks on ``barrier_figures`` (with its ``imagined_loop``, the closed-loop check)."""
    enough = figures["off_data_samples"] >= THRESHOLDS["off_data_samples"][1]
    checks = [
        make_check("off_data_samples", figures["off_data_samples"]),
        make_check("barrier_separation_auc", figures["separation_auc"] if enough else None),
        make_check("data_below_margin", figures["data_below_margin"]),
        make_check("barrier_prediction_corr", figures["prediction_corr"]),
        make_check("barrier_holes_off_data", holes_off_data(figures["barrier_by_distance"]), HOLES_ADVISORY),
    ]
    negatives = figures.get("training_negatives")
    if negatives is not None and "error" not in negatives:  # replayed only where the BC density is at hand
        checks.append(make_check("training_negatives", negatives["negatives"]))
    if figures.get("stop_leaves_data") is not None:  # reports saved before it have none
        checks.append(make_check("stop_leaves_data", figures["stop_leaves_data"], STOP_ADVISORY))
    if figures.get("demonstrations_unchanged") is not None:
        checks.append(
            make_check("demonstrations_unchanged", figures["demonstrations_unchanged"], UNCHANGED_ADVISORY)
        )
    loop = figures.get("imagined_loop")
    if loop is not None:
        because = CLOSED_LOOP_ADVISORY
        if loop["verdict"] == "inconclusive":
            because = (
                "no imagination in which the unfiltered references leave the data and the data's own actions "
                "stay on it: nothing was tested"
            )
        checks.append(make_check("closed_loop_exit_rate", loop["exit_rate_beyond_drift"], because))
    return checks


def report_filter(policy, margin: dict | None = None, config=None):
    """The ``IDBFQPFilter`` the closed-loop check runs: ``config`` (a ``SafetyFilteredConfig``; ``None``: the
    checkpoint's settings), with a calibrated ``margin`` (``MarginCalibration.to_dict()``) when there is one."""
    import dataclasses

    from idbf_lr.filters.barrier_filter import make_idbf_filter
    from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig

    config = config or SafetyFilteredConfig()
    if margin is not None:
        ood = dataclasses.replace(config.ood, barrier_floor=margin["barrier_floor"])
        config = dataclasses.replace(config, b0=margin["b0"], ood=ood)
    return make_idbf_filter(policy, config)


def trust_report(
    checkpoint: str | Path,
    root: str | Path,
    repo_id: str,
    *,
    holdout_fraction: float = 0.1,
    max_episodes: int = 40,
    seed: int = 0,
    calibrate: bool = False,
    off_data_starts: int | None = None,
    closed_loop: bool = False,
    loop_config=None,
    filter_config=None,
) -> TrustReport:
    """The trust report of a ``latent_world_model``, ``bc_density`` or ``idbf`` checkpoint on the held-out
    episodes of the dataset at ``root`` (``split_episodes``'s last ``holdout_fraction``; 1.0: all of a
    separate test set).

    ``calibrate`` (an idbf): also calibrate b0 and the floor from the same figures
    (``idbf_lr.eval.margin.calibrate_margin``; in ``figures["margin"]``, written by nothing here, or why not
    in ``figures["margin_error"]``) and check the share of data below the calibrated b0. ``off_data_starts``: held-out latents propagated off the
    data (more: steadier figures, slower; default ``REPORT_STARTS``, ``CALIBRATION_STARTS`` to calibrate).
    ``closed_loop`` (an idbf): also run the filter, as ``make_idbf_filter`` builds it from the checkpoint (with
    the calibrated margin when ``calibrate`` set one), in the world model's imagination (``loop_config``, an
    ``ImaginedLoopConfig``; ``None``: its defaults) and check how many imagined trajectories it lets leave;
    ``filter_config``: a ``SafetyFilteredConfig`` for that filter (a wider action box, another fallback; its
    ``None`` fields are the checkpoint's, b0 and the floor the calibrated ones when there are; without a
    calibration its b0 is also the margin of ``data_below_margin``)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from idbf_lr.eval.barrier import load_episodes
    from idbf_lr.eval.model_report import evaluate_bc_density, evaluate_checkpoint
    from idbf_lr.policies.loading import load_policy
    from idbf_lr.splits import split_episodes

    loaded = load_policy(checkpoint, ("latent_world_model", "bc_density", "idbf"), processors=False)
    policy_type = loaded.policy.config.type
    if closed_loop and policy_type != "idbf":
        raise ValueError(
            f"the closed-loop check runs a barrier's filter: {checkpoint} is a {policy_type}, not an idbf"
        )
    figures: dict[str, Any] = {}
    bank = None
    if policy_type == "bc_density":
        bc = evaluate_bc_density(checkpoint, root, repo_id, holdout_fraction=holdout_fraction)
        figures["bc_density"] = bc
        checks = bc_density_checks(bc)
    else:
        world_model = evaluate_checkpoint(checkpoint, root, repo_id, holdout_fraction=holdout_fraction)
        figures["world_model"] = world_model
        figures["heldout_episodes"] = int(world_model["num_heldout_episodes"])
        config = loaded.policy.config
        carried = (
            (config.state_key, tuple(config.proprio_state_indices))
            if getattr(config, "proprio_in_latent", False) and config.proprio_state_indices
            else None
        )
        checks = world_model_checks(world_model, carried)
    if policy_type == "idbf":
        policy = loaded.policy.eval()
        meta = LeRobotDatasetMetadata(repo_id, root=root)
        held = split_episodes(meta.total_episodes, holdout_fraction).held_out[-max_episodes:]
        if len(held) < 2:  # nothing to score B on against the data's own latents: every check fails
            figures["barrier"] = {
                "heldout_episodes": len(held),
                "error": "needs at least 2 held-out episodes",
            }
            checks += [make_check(name, None) for name in BARRIER_CHECKS]
        else:
            episodes = load_episodes(repo_id, root, held, policy.config.image_key, policy.config.state_key)
            if off_data_starts is None:
                off_data_starts = CALIBRATION_STARTS if calibrate else REPORT_STARTS
            barrier = barrier_figures(policy, episodes, seed=seed, max_starts=off_data_starts)
            if calibrate:
                from idbf_lr.eval.margin import calibrate_margin

                try:
                    margin = calibrate_margin(
                        barrier["b_exit_values"],
                        barrier["b_data_values"],
                        barrier["b_doomed_values"],
                        barrier["doomed_trajectories"],
                    )
                except ValueError as error:  # the report stands; no margin can be set from it
                    figures["margin_error"] = str(error)
                else:
                    figures["margin"] = margin.to_dict()
                    at_margin(barrier, margin.b0)
                bank = demonstration_bank(policy, episodes, barrier)
                figures["demonstration_bank"] = {"points": bank.size, "episodes": len(episodes)}
            elif filter_config is not None and filter_config.b0 is not None:  # the margin asked for
                at_margin(barrier, float(filter_config.b0))
            if bank is not None and filter_config is not None and filter_config.fallback.mode == "data":
                policy.set_demonstration_bank(bank)  # the filter falls back on the bank it will ship with
            unavailable = sampler_unavailable(policy)
            barrier["training_negatives"] = (
                {"error": unavailable}
                if unavailable
                else training_negatives(
                    policy, episodes, barrier["latents_values"], int(policy.filter_settle_steps), seed
                )
            )
            barrier["demonstrations_unchanged"] = demonstrations_unchanged(
                report_filter(policy, figures.get("margin"), filter_config),
                episodes,
                barrier["latents_values"],
                int(policy.filter_settle_steps),
            )
            if closed_loop:
                barrier["imagined_loop"] = closed_loop_figures(
                    policy,
                    episodes,
                    barrier["latents_values"],
                    barrier["off_data_test_values"],
                    lambda: report_filter(policy, figures.get("margin"), filter_config),
                    loop_config,
                )
            figures["barrier"] = {k: v for k, v in barrier.items() if not k.endswith("_values")}
            checks += barrier_checks(barrier)
    return TrustReport(policy_type, str(checkpoint), f"{repo_id} at {root}", checks, figures, bank)


def at_margin(barrier: dict[str, Any], b0: float) -> None:
    """Re-read ``barrier_figures``' figures that depend on the margin at ``b0`` (in place)."""
    barrier["b0"] = b0
    barrier["data_below_margin"] = float((barrier["b_data_values"] < b0).mean())
    barrier["barrier_by_distance"] = barrier_by_distance(
        barrier["b_along_values"], barrier["distance_along_values"], b0
    )


def demonstration_bank(policy, episodes: list, barrier: dict[str, Any]):
    """The ``DemonstrationBank`` of the held-out ``episodes``: the filter's latents there (``barrier``, the
    figures of ``barrier_figures``) with the actions demonstrated at them."""
    from idbf_lr.eval.demonstration_bank import bank_from_episodes

    return bank_from_episodes(
        barrier["latents_values"],
        [episode.actions for episode in episodes],
        settle_steps=int(policy.filter_settle_steps),
    )
