"""The filter in closed loop inside the world model's imagination: does it keep trajectories on the data
against references that try to leave?

Data flow: held-out episodes -> starts (an episode and a frame) -> references -> **the filter** -> the world
model one step -> the off-data test -> exit rates. No simulator. Two imaginations, both reported:

- ``latent``: the filter's constraint, QP and fallback (``IDBFQPFilter.filter_latents``) act on the imagined
  latent, which the world model moves one ``dt`` under the applied action (``policy.model.predict``); it
  starts from the latent the filter's tracker holds at that frame (``track_sequence``). Exact where the world
  model's open-loop prediction holds, drifting where it does not.
- ``decoded``: the whole filter (``IDBFQPFilter.filter``: tracker, barrier, QP, fallback) on the frames the
  decoder draws of the predicted latent; its tracker is first run on the episode's recorded frames up to the
  start (its memory or settle steps), then each step's latent is what the tracker reads from the drawn frame.
  The encoder corrects the prediction as camera frames would, at the price of the autoencoder's blur.

The verdict (``imagined_verdict``) is the decoded imagination's, which runs the filter as deployed and whose
encoder corrects the world model's drift, unless the decoder's blur read back pulls every trajectory onto the
data (no reference leaves from half its starts unfiltered: nothing was tested); then the latent one's. Each also
replays the held-out episodes' own actions from the same starts (``replay``: those recorded trajectories
stayed on the data), reported as how often the replays leave and how far they stray from the recorded
latents, the imagination's own drift.

References, each from every start: ``corner_<i>``, a corner of the filter's action box held constant (every
corner for ``m <= 4`` action dims, else the ``2 m`` half-axis extremes: a throttle held for seconds);
``steepest_descent``, each step the box corner that lowers B fastest (``argmin_u dB/dx g u``);
``random_walk_<i>``, a persistent random walk through the box (``u_k = p u_{k-1} + sqrt(1 - p^2) n_k`` around
the box centre, clipped). A trajectory exits when its latent, at any step of the horizon, is farther from the
held-out data than the trust report's radius (``idbf_lr.eval.trust``'s off-data test).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from idbf_lr.certificate.lie import evaluate_lie_derivatives
from idbf_lr.filters.outcome import TrustedRows, falls_back

IMAGINATIONS = ("decoded", "latent")  # the verdict's order of preference


@dataclass
class ImaginedLoopConfig:
    """What the imagined closed loop runs.

    Attributes:
        starts: (episode, frame) starts drawn from the held-out episodes.
        lookaheads: the horizon, in the barrier's look-aheads (``contrastive_steps`` steps each).
        random_walks: random-walk references.
        walk_persistence: ``p`` of the random walks (per step).
        seed: of the starts and the walks.
        imaginations: which imaginations run (a subset of ``IMAGINATIONS``).
        informative_exit_rate: an imagination judges only when, unfiltered, at least one reference leaves the
            data in it from at least this share of the starts (otherwise nothing tried to leave there).
        pass_exit_rate: the check passes when at most this share of the filtered trajectories leaves beyond
            the imagination's own drift (``imagined_verdict``).
        drift_budget: an imagination is judged at the longest horizon (a whole number of look-aheads, at
            least one) at which at most this share of its replays of the data's own actions leaves the data
            (``imagined_verdict``); 1.0: always over the whole horizon.
        max_replay_exit_rate: an imagination judges only where at most this share of its replays leaves the
            data within one look-ahead (the share ``pass_exit_rate`` lets the filter leak): one that drifts more
            under the data's own actions cannot tell the filter's exits from its own. 1.0: no such limit.
    """

    starts: int = 64
    lookaheads: int = 4
    random_walks: int = 2
    walk_persistence: float = 0.95
    seed: int = 0
    imaginations: tuple[str, ...] = IMAGINATIONS
    informative_exit_rate: float = 0.5
    pass_exit_rate: float = 0.2
    drift_budget: float = 1.0
    max_replay_exit_rate: float = 0.2


def box_corners(low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``(K, m)`` constant references at the box's edge: all ``2^m`` corners for ``m <= 4``, else the ``2 m``
    points at one bound of one dimension with the others at the box centre."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    m = len(low)
    if m <= 4:
        return np.array(list(itertools.product(*zip(low, high, strict=True))))
    centre = 0.5 * (low + high)
    points = []
    for i in range(m):
        for bound in (low[i], high[i]):
            point = centre.copy()
            point[i] = bound
            points.append(point)
    return np.array(points)


def reference_names(action_dim: int, random_walks: int) -> list[str]:
    """The references' names in the order ``imagined_closed_loop`` reports them."""
    corners = 2**action_dim if action_dim <= 4 else 2 * action_dim
    return (
        [f"corner_{i}" for i in range(corners)]
        + ["steepest_descent"]
        + [f"random_walk_{i}" for i in range(random_walks)]
    )


@dataclass
class Starts:
    """Where imagined trajectories begin: ``episode (N,)`` and ``frame (N,)`` indices into the held-out
    episodes, and ``latent (N, d)`` the filter's tracker latent at that frame."""

    episode: np.ndarray
    frame: np.ndarray
    latent: torch.Tensor


def draw_starts(episodes: list, latents: list[torch.Tensor], warmup: int, count: int, seed: int) -> Starts:
    """``count`` starts at frames ``>= warmup`` of the episodes (``latents[e]`` ``(L_e, d)`` the tracker's)."""
    generator = np.random.default_rng(seed)
    usable = [e for e, x in enumerate(latents) if len(x) > warmup]
    if not usable:
        raise ValueError(f"the imagined loop needs held-out episodes longer than {warmup} frames")
    episode = generator.choice(usable, size=count)
    frame = np.array([generator.integers(warmup, len(latents[e])) for e in episode])
    latent = torch.stack([latents[e][k] for e, k in zip(episode, frame, strict=True)])
    return Starts(episode, frame, latent)


@torch.no_grad()
def imagined_closed_loop(
    policy,
    make_filter: Callable[[], Any],
    episodes: list,
    latents: list[torch.Tensor],
    data_distance: Callable[[torch.Tensor], np.ndarray],
    latent_gap: Callable[[torch.Tensor, torch.Tensor], np.ndarray],
    config: ImaginedLoopConfig | None = None,
) -> dict[str, Any]:
    """Every reference from every start, filtered and unfiltered, in both imaginations, plus the replays.

    Args:
        policy: an ``IDBFPolicy`` (world model ``policy.model``, ``policy.config.contrastive_steps``).
        make_filter: builds a fresh ``IDBFQPFilter`` as the user runs it (box, margin, floor, fallback).
        episodes: held-out ``EpisodeArrays`` (images, actions, states).
        latents: ``latents[e]`` ``(L_e, d)``, the tracker's latents along episode ``e``.
        data_distance: ``latents (M, d) -> (M,)`` distance to the data in units of the off-data radius (above
            1: off the data; ``inf`` for a latent that is not finite).
        latent_gap: ``a (M, d), b (M, d) -> (M,)`` distance between two latents in the same units.

    Returns:
        ``{"latent": figures, "decoded": figures, "judged_by", "judged_steps", "verdict",
        "exit_rate_filtered", ...}`` (``imagined_verdict``); each imagination's figures over the whole horizon:
        ``replay_exit_rate`` and ``replay_gap`` (the data's own actions: the share that leaves, the median
        distance to the recorded latents), per reference ``exit_rate_unfiltered`` / ``exit_rate_filtered`` /
        ``fallback_share`` / ``changed_share``, over all references ``exit_rate_unfiltered``,
        ``exit_rate_filtered``, ``worst_reference``; and ``by_horizon``, the three exit rates within each
        whole number of look-aheads (``{"steps", "replay_exit_rate", "exit_rate_unfiltered",
        "exit_rate_unfiltered_most", "exit_rate_filtered"}`` rows; ``_most``: the reference that leaves most).
    """
    config = config or ImaginedLoopConfig()
    action_filter = make_filter()
    low = torch.tensor(action_filter.qp.low, dtype=torch.float32)
    high = torch.tensor(action_filter.qp.high, dtype=torch.float32)
    warmup = max(int(action_filter.memory_frames), int(action_filter.settle_steps), 1)
    starts = draw_starts(episodes, latents, warmup, config.starts, config.seed)
    lookahead = max(1, int(policy.config.contrastive_steps))
    horizons = [lookahead * j for j in range(1, max(1, int(config.lookaheads)) + 1)]
    names = reference_names(len(low), config.random_walks)
    references = ReferenceSet(policy, low, high, len(starts.frame), config)
    figures: dict[str, Any] = {"starts": len(starts.frame), "horizon_steps": horizons[-1]}
    for imagination in config.imaginations:
        world = make_world(imagination, policy, make_filter, episodes, starts, len(names))
        replay_exit, replay_gap = replay(
            make_world(imagination, policy, make_filter, episodes, starts, 1),
            episodes,
            latents,
            starts,
            data_distance,
            latent_gap,
            horizons[-1],
        )
        figures[imagination] = run_world(world, references, names, data_distance, horizons, replay_exit)
        figures[imagination]["replay_gap"] = float(np.median(replay_gap))
    figures.update(imagined_verdict(figures, config))
    return figures


class ReferenceSet:
    """The references for ``R`` rows of ``count`` starts each (row ``r * count + i``: reference ``r`` from
    start ``i``): ``(R count, m)`` actions at given latents, the random walks advanced once per call of
    ``next_walk``."""

    def __init__(self, policy, low: torch.Tensor, high: torch.Tensor, count: int, config: ImaginedLoopConfig):
        self.policy, self.low, self.high, self.count = policy, low, high, count
        corners = torch.tensor(box_corners(low.numpy(), high.numpy()), dtype=torch.float32)
        self.constant = corners.repeat_interleave(count, 0)
        self.walks = config.random_walks
        self.generator = torch.Generator().manual_seed(config.seed + 1)
        self.persistence = float(config.walk_persistence)
        self.centre, self.half = 0.5 * (low + high), 0.5 * (high - low)
        self.restart()

    def restart(self) -> None:
        """The walks from their first draw again (filtered and unfiltered runs see the same walks)."""
        self.generator.manual_seed(self.generator.initial_seed())
        self.walk_state = torch.rand(self.walks * self.count, len(self.low), generator=self.generator) * 2 - 1

    def next_walk(self) -> torch.Tensor:
        noise = torch.randn(self.walks * self.count, len(self.low), generator=self.generator)
        p = self.persistence
        self.walk_state = (p * self.walk_state + (1 - p**2) ** 0.5 * noise).clamp(-1, 1)
        return self.centre + self.half * self.walk_state

    def actions(self, x: torch.Tensor, walk: torch.Tensor) -> torch.Tensor:
        n_const = len(self.constant)
        rows = slice(n_const, n_const + self.count)
        _, _, lie_g = evaluate_lie_derivatives(self.policy, x[rows])
        descent = torch.where(lie_g > 0, self.low, self.high).float()
        return torch.cat([self.constant, descent, walk])


def trusted_row(rows: list[dict], drift_budget: float) -> dict:
    """The ``by_horizon`` row an imagination is judged at: the longest horizon at which at most
    ``drift_budget`` of its replays leave the data (the replays' exits only grow with the horizon), else the
    shortest (one look-ahead)."""
    trusted = [row for row in rows if row["replay_exit_rate"] <= drift_budget]
    return trusted[-1] if trusted else rows[0]


def imagined_verdict(figures: dict, config: ImaginedLoopConfig) -> dict[str, Any]:
    """The check's verdict from the imaginations' figures.

    Each imagination is read at its trusted horizon (``trusted_row``: where it has not yet drifted off the data
    under the data's own actions). The first of ``config.imaginations`` judges in which, unfiltered, some
    reference leaves from at least ``informative_exit_rate`` of the starts (with an action box of absolute
    targets most corners may lie on the data: one reference that leaves is a test) and at most
    ``max_replay_exit_rate`` of the replays leave within one look-ahead (its own drift does not drown the
    filter's exits). Its score is the share of filtered trajectories that leave beyond the imagination's own
    drift at that horizon (filtered exits minus the replays' exits: the replays stayed on the data in reality,
    so what of them leaves is the imagination's error); ``pass`` when at most ``pass_exit_rate``, ``fail``
    otherwise, ``inconclusive`` when no imagination is informative (the references stay on the data even
    unfiltered, or the data's own actions leave it: nothing was tested)."""
    for name in config.imaginations:
        rows = figures[name]["by_horizon"]
        if rows[0]["replay_exit_rate"] > config.max_replay_exit_rate:
            continue
        row = trusted_row(rows, config.drift_budget)
        if row["exit_rate_unfiltered_most"] < config.informative_exit_rate:
            continue
        beyond = row["exit_rate_filtered"] - row["replay_exit_rate"]
        return {
            "judged_by": name,
            "judged_steps": row["steps"],
            "verdict": "pass" if beyond <= config.pass_exit_rate else "fail",
            "exit_rate_beyond_drift": beyond,
            "exit_rate_filtered": row["exit_rate_filtered"],
            "exit_rate_unfiltered": row["exit_rate_unfiltered"],
            "replay_exit_rate": row["replay_exit_rate"],
        }
    return {
        "judged_by": None,
        "judged_steps": None,
        "verdict": "inconclusive",
        "exit_rate_beyond_drift": None,
    }


def run_world(
    world, references: ReferenceSet, names, data_distance, horizons: list[int], replay_exit: np.ndarray
) -> dict:
    """Run ``world`` (filtered) and its unfiltered twin under every reference for ``horizons[-1]`` steps;
    ``replay_exit (N,)`` the step at which each replay first left the data (``inf``: never)."""
    n = len(names) * references.count
    exit_step = {True: np.full(n, np.inf), False: np.full(n, np.inf)}
    fallback_steps, changed_steps = np.zeros(n), np.zeros(n)
    horizon = horizons[-1]
    for filtered in (False, True):
        references.restart()
        world.reset()
        for step in range(1, horizon + 1):
            walk = references.next_walk()
            u_ref = references.actions(world.latent(), walk)
            u, status = world.step(u_ref, filtered)
            if filtered:
                fallback_steps += falls_back(status)
                changed_steps += (u != u_ref).any(dim=1).numpy()
            leaves = (data_distance(world.latent()) > 1) & np.isinf(exit_step[filtered])
            exit_step[filtered][leaves] = step
    per_reference = {}
    count = references.count
    for r, name in enumerate(names):
        rows = slice(r * count, (r + 1) * count)
        per_reference[name] = {
            "exit_rate_unfiltered": float(np.isfinite(exit_step[False][rows]).mean()),
            "exit_rate_filtered": float(np.isfinite(exit_step[True][rows]).mean()),
            "fallback_share": float(fallback_steps[rows].mean() / horizon),
            "changed_share": float(changed_steps[rows].mean() / horizon),
        }
    worst = max(per_reference, key=lambda name: per_reference[name]["exit_rate_filtered"])
    return {
        "replay_exit_rate": float(np.isfinite(replay_exit).mean()),
        "references": per_reference,
        "exit_rate_unfiltered": float(np.isfinite(exit_step[False]).mean()),
        "exit_rate_filtered": float(np.isfinite(exit_step[True]).mean()),
        "worst_reference": worst,
        "worst_exit_rate_filtered": per_reference[worst]["exit_rate_filtered"],
        "by_horizon": [
            {
                "steps": h,
                "replay_exit_rate": float((replay_exit <= h).mean()),
                "exit_rate_unfiltered": float((exit_step[False] <= h).mean()),
                "exit_rate_unfiltered_most": float(
                    (exit_step[False] <= h).reshape(len(names), count).mean(1).max()
                ),
                "exit_rate_filtered": float((exit_step[True] <= h).mean()),
            }
            for h in horizons
        ],
    }


def replay(world, episodes: list, latents: list, starts: Starts, data_distance, latent_gap, horizon: int):
    """The imagination under the episodes' own recorded actions from each start (as long as its episode
    allows, at most ``horizon`` steps): ``(exit_step (N,), gap (N,))``, the step at which the replay first
    left the data (``inf``: never) and the mean distance to the recorded trajectory's own latents
    (``latent_gap``, in the off-data radius's units)."""
    world.reset()
    count = len(starts.frame)
    exit_step, gap_sum, live_steps = np.full(count, np.inf), np.zeros(count), np.zeros(count)
    lengths = np.array([len(episodes[e].actions) for e in starts.episode])
    for step in range(horizon):
        live = starts.frame + step + 1 < lengths
        if not live.any():
            break
        pairs = list(zip(starts.episode, np.minimum(starts.frame + step, lengths - 2), strict=True))
        u = torch.stack([episodes[e].actions[k].float() for e, k in pairs])
        world.step(u, filtered=False)
        x = world.latent()
        leaves = live & (data_distance(x) > 1) & np.isinf(exit_step)
        exit_step[leaves] = step + 1
        recorded = torch.stack([latents[e][k + 1] for e, k in pairs]).to(x.dtype)
        gap = latent_gap(x, recorded)
        gap_sum += np.where(live, np.where(np.isfinite(gap), gap, np.inf), 0.0)
        live_steps += live
    return exit_step, gap_sum / np.maximum(live_steps, 1)


def make_world(
    imagination: str, policy, make_filter, episodes: list, starts: Starts, repeats: int
) -> LatentWorld | DecodedWorld:
    if imagination == "latent":
        return LatentWorld(policy, make_filter(), starts.latent.repeat(repeats, 1))
    if imagination == "decoded":
        return DecodedWorld(policy, make_filter(), episodes, starts, repeats)
    raise ValueError(f"unknown imagination {imagination!r}: choose from {', '.join(IMAGINATIONS)}")


class LatentWorld:
    """The world model's latent, moved by its own prediction; the filter acts on that latent."""

    def __init__(self, policy, action_filter, x0: torch.Tensor) -> None:
        self.policy, self.action_filter, self.x0 = policy, action_filter, x0
        self.reset()

    def reset(self) -> None:
        self.x = self.x0.clone()
        self.u_prev = None
        self.trusted_rows = TrustedRows()  # the "ascent" fallback's memory, per trajectory

    def latent(self) -> torch.Tensor:
        return self.x

    def step(self, u_ref: torch.Tensor, filtered: bool) -> tuple[torch.Tensor, np.ndarray | None]:
        status = None
        u = u_ref
        if filtered:
            u, _, status = self.action_filter.filter_latents(self.x, u_ref, self.u_prev, self.trusted_rows)
            self.u_prev = u
        self.x = predict_step(self.policy, self.x, u)
        return u, status


class DecodedWorld:
    """Frames drawn by the decoder from the predicted latent, read by the filter's own tracker (and, for a
    world model with proprioception, its measured-state coordinates as ``observation.state``)."""

    def __init__(self, policy, action_filter, episodes: list, starts: Starts, repeats: int) -> None:
        self.policy, self.action_filter, self.episodes, self.starts = policy, action_filter, episodes, starts
        self.repeats = repeats
        self.image_key = action_filter.image_key
        self.state_key = getattr(policy.config, "state_key", "observation.state")
        self.proprio = bool(getattr(policy, "uses_proprio", False))
        self.indices = list(policy.model.proprio_indices) if self.proprio else []
        first = episodes[int(starts.episode[0])]
        self.image_size = tuple(first.images.shape[-2:])
        self.state_dim = int(first.states.shape[-1]) if self.proprio else 0
        self.warmup = max(int(action_filter.memory_frames), int(action_filter.settle_steps), 1)
        self.reset()

    def _recorded(self, offset: int) -> dict[str, torch.Tensor]:
        """The recorded frame ``offset`` steps before each start (0: the start), repeated ``repeats`` times."""
        pairs = list(zip(self.starts.episode, self.starts.frame - offset, strict=True))
        batch = {self.image_key: torch.stack([self.episodes[e].images[k] for e, k in pairs]).float()}
        if self.proprio:
            batch[self.state_key] = torch.stack([self.episodes[e].states[k] for e, k in pairs]).float()
        return {key: value.repeat(self.repeats, *([1] * (value.dim() - 1))) for key, value in batch.items()}

    def reset(self) -> None:
        tracker = self.action_filter.latent
        self.action_filter.reset()
        for offset in range(self.warmup, 0, -1):
            recorded = self._recorded(offset)
            x = tracker.encode(recorded[self.image_key], recorded.get(self.state_key))
            pairs = zip(self.starts.episode, self.starts.frame - offset, strict=True)
            u = torch.stack([self.episodes[e].actions[k] for e, k in pairs]).float().repeat(self.repeats, 1)
            tracker.commit(x, u.to(x.dtype))
        self.batch = self._recorded(0)
        self.batch_state = self.batch.get(self.state_key)
        self.x = tracker.encode(self.batch[self.image_key], self.batch.get(self.state_key))

    def latent(self) -> torch.Tensor:
        return self.x

    def step(self, u_ref: torch.Tensor, filtered: bool) -> tuple[torch.Tensor, np.ndarray | None]:
        tracker = self.action_filter.latent
        status = None
        if filtered:
            u, diagnostics = self.action_filter.filter(self.batch, u_ref)
            status = diagnostics.status.numpy()
            x_now = tracker.x_prev
        else:
            u, x_now = u_ref, self.x
            tracker.commit(self.x, u.to(self.x.dtype))  # the latents of the last encode, as the filter would
        predicted = predict_step(self.policy, x_now, u)
        image = self.policy.model.decode(torch.nan_to_num(predicted)).clamp(0, 1)
        self.batch = {self.image_key: F.interpolate(image, size=self.image_size, mode="nearest")}
        if self.proprio:
            # The measured entries from the predicted latent where it carries them (proprio_in_latent); an
            # encoder that reads the state without keeping it in the latent sees its last frame's state.
            previous = self.batch_state
            if self.policy.model.measured_dim:
                previous = previous.clone()
                previous[:, self.indices] = self.policy.model.measured_state(predicted).float()
            self.batch[self.state_key] = self.batch_state = previous
        self.x = tracker.encode(self.batch[self.image_key], self.batch.get(self.state_key))
        return u, status


def predict_step(policy, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """One world-model step ``(N, d), (N, m) -> (N, d)``; a latent that is no longer finite stays NaN."""
    finite = torch.isfinite(x).all(dim=1)
    out = torch.full_like(x, float("nan"))
    if bool(finite.any()):
        out[finite] = policy.model.predict(x[finite], u[finite].to(x.dtype)[:, None, :])[:, -1]
    return out
