"""Two barriers trained on the same data with different training seeds: do they agree where the data ends?

Data flow: held-out episodes -> each checkpoint's own tracker (its world model) -> B along the settled frames
-> **rank correlation of the two B's and the share of frames where one filter holds ``B >= b0`` and the other
does not** -> two advisory checks of ``idbf-lr check --against``; the second barrier's own report (its closed
loop included when the first's has one) -> **the checks whose verdicts differ** -> a third advisory check. A
barrier the data determines is nearly the same function whatever the seed; where two seeds disagree, the report
of either says more about its seed than about the data.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from idbf_lr.eval.trust import Check, make_check

SEED_ADVISORY = (
    "two seeds may differ where the data says little; where they do, train a third or collect more data before "
    "trusting the one that passed"
)


def _ranks(values: np.ndarray) -> np.ndarray:
    """``(N,)`` average ranks (ties share the mean of their positions, so a constant B has no order)."""
    order = np.argsort(values, kind="stable")
    sorted_values = values[order]
    starts = np.flatnonzero(np.r_[True, sorted_values[1:] != sorted_values[:-1]])
    ends = np.r_[starts[1:], len(values)]
    ranks = np.empty(len(values), dtype=np.float64)
    for start, end in zip(starts, ends, strict=True):
        ranks[order[start:end]] = (start + end - 1) / 2.0
    return ranks


def settled_barrier(policy, episodes: list) -> np.ndarray:
    """``B`` (float64) at every settled frame of ``episodes`` (``EpisodeArrays``), as the filter's tracker
    of ``policy`` (an ``IDBFPolicy``: its memory and settle steps) encodes them, concatenated."""
    from idbf_lr.filters.latent import track_sequence

    memory, settle = int(policy.filter_memory_frames), int(policy.filter_settle_steps)
    proprio = bool(getattr(policy, "uses_proprio", False))
    values = []
    with torch.no_grad():
        for episode in episodes:
            x = track_sequence(
                policy, episode.images, episode.actions, episode.states if proprio else None, memory
            )
            values.append(policy.barrier(x[min(settle, len(x) - 1) :]).double().numpy())
    return np.concatenate(values)


def seed_agreement(first, second, episodes: list) -> dict[str, Any]:
    """How two barriers (``IDBFPolicy``, the same data, two training seeds) agree on ``episodes``.

    Returns:
        ``{"frames", "rank_correlation" (Spearman's, of B over the settled frames), "decision_disagreement"
        (share of frames where exactly one of ``B >= b0`` holds, each with its own ``filter_margin``), "b0":
        [first, second], "barrier_floor": [first, second]}``.
    """
    b_first, b_second = settled_barrier(first, episodes), settled_barrier(second, episodes)
    if b_first.shape != b_second.shape:
        raise ValueError(
            f"the two barriers settle after different frames ({len(b_first)} and {len(b_second)} settled frames): "
            "compare checkpoints with the same filter_settle_steps"
        )
    finite = np.isfinite(b_first) & np.isfinite(b_second)
    if not finite.any():
        raise ValueError("neither barrier gives a finite B on any settled held-out frame")
    b_first, b_second = b_first[finite], b_second[finite]
    r1, r2 = _ranks(b_first), _ranks(b_second)
    spread = r1.std() * r2.std()
    rank_corr = float(((r1 - r1.mean()) * (r2 - r2.mean())).mean() / spread) if spread > 0 else float("nan")
    margins = (float(first.filter_margin), float(second.filter_margin))
    disagree = (b_first >= margins[0]) != (b_second >= margins[1])
    return {
        "frames": int(len(b_first)),
        "rank_correlation": rank_corr,
        "decision_disagreement": float(disagree.mean()),
        "b0": list(margins),
        "barrier_floor": [float(first.filter_barrier_floor), float(second.filter_barrier_floor)],
    }


def seed_checks(figures: dict[str, Any]) -> list[Check]:
    """The advisory checks of ``seed_agreement``'s figures (and of ``differing_verdicts``' where present)."""
    checks = [
        make_check("seed_rank_correlation", figures["rank_correlation"], SEED_ADVISORY),
        make_check("seed_decision_disagreement", figures["decision_disagreement"], SEED_ADVISORY),
    ]
    if "differing_checks" in figures:
        checks.append(make_check("seed_verdicts_differ", len(figures["differing_checks"]), SEED_ADVISORY))
    return checks


def differing_verdicts(first, second) -> list[dict[str, Any]]:
    """The checks of ``first`` (a ``TrustReport``) that ``second`` also ran and where one passes and the other
    does not: ``[{"name", "verdicts": [first, second], "values": [first, second]}]``, in ``first``'s order
    (the seed checks themselves left out)."""
    theirs = {check.name: check for check in second.checks}
    differing = []
    for check in first.checks:
        other = theirs.get(check.name)
        if other is None or check.name.startswith("seed_") or check.passed == other.passed:
            continue
        differing.append(
            {
                "name": check.name,
                "verdicts": [check.verdict, other.verdict],
                "values": [check.value, other.value],
            }
        )
    return differing


def seed_line(figures: dict[str, Any], other: str) -> str:
    """The report's lines (one, or two with the second report) on what the comparison with ``other`` found."""
    b0, floor = figures["b0"], figures["barrier_floor"]
    line = (
        f"  against {other}: B rank correlation {figures['rank_correlation']:.3f} over {figures['frames']} "
        f"settled held-out frames; B >= b0 differs on {100 * figures['decision_disagreement']:.1f} % of them "
        f"(b0 {b0[0]:.4g} and {b0[1]:.4g}, floors {floor[0]:.4g} and {floor[1]:.4g})"
    )
    if "differing_checks" not in figures:
        return line
    differing = figures["differing_checks"]
    head = f"  its own report {'PASSED' if figures['second_passed'] else 'FAILED'} ({figures['second_checks']} checks)"
    if not differing:
        return f"{line}\n{head}; every verdict is the same as this one's"
    shown = ", ".join(
        f"{d['name']} ({d['verdicts'][0]} {_shown(d['values'][0])} here, {d['verdicts'][1]} "
        f"{_shown(d['values'][1])} there)"
        for d in differing
    )
    return f"{line}\n{head}; the verdicts differ on {len(differing)}: {shown}"


def _shown(value: float | None) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.3g}"


def compare_with_seed(
    report,
    against: str,
    root: str,
    repo_id: str,
    holdout_fraction: float,
    max_episodes: int = 40,
    second_report=None,
):
    """Add ``seed_agreement`` of ``report``'s idbf checkpoint and the idbf at ``against`` on the report's
    held-out episodes to ``report`` (its figures and the advisory checks); the first barrier's b0 is the
    calibrated one when the report calibrated one (pass the second seed's calibrated copy, so that both come
    from the data). ``second_report``: the ``TrustReport`` of ``against`` on the same data, whose verdicts are
    compared check by check (``differing_verdicts``). One-line ``ValueError`` for a checkpoint that is no
    idbf."""
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from idbf_lr.eval.barrier import load_episodes
    from idbf_lr.policies.loading import load_policy
    from idbf_lr.splits import split_episodes

    policies = []
    for path in (report.checkpoint, against):
        policy = load_policy(path, ("latent_world_model", "bc_density", "idbf"), processors=False).policy
        if policy.config.type != "idbf":
            raise ValueError(
                f"--against compares two barriers: {path} is a {policy.config.type}, not an idbf"
            )
        policies.append(policy.eval())
    first, second = policies
    margin = report.figures.get("margin")
    if margin is not None:
        first.config.filter_margin, first.config.filter_barrier_floor = margin["b0"], margin["barrier_floor"]
    meta = LeRobotDatasetMetadata(repo_id, root=root)
    held = split_episodes(meta.total_episodes, holdout_fraction).held_out[-max_episodes:]
    episodes = load_episodes(repo_id, root, held, first.config.image_key, first.config.state_key)
    figures = {**seed_agreement(first, second, episodes), "against": str(against)}
    if second_report is not None:
        figures["differing_checks"] = differing_verdicts(report, second_report)
        figures["second_passed"], figures["second_checks"] = second_report.passed, len(second_report.checks)
    report.figures["seed_agreement"] = figures
    report.checks.extend(seed_checks(figures))
    return report
