"""The imagined closed loop's references, run in the simulator: the judge its verdict is validated against.

Data flow: env reset -> pi_ref for the filter's warm-up -> **a reference that tries to leave** (a corner of
the env's action box held constant, or a persistent random walk, as in ``idbf_lr.eval.imagined_loop``) for
the same horizon -> the env's own judge (``info["collision"]``: nav's obstacle and walls, driving's wall
contact, push's data region). Filtered and unfiltered, every reference from every start; a trajectory
exits when it collides at any step of the horizon. The steepest descent of B is left out: it needs B of a
state the simulator does not encode.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from idbf_lr.eval.imagined_loop import box_corners


@dataclass
class SimReferenceConfig:
    """What the simulator judge runs.

    Attributes:
        env: "nav" | "driving" | "push".
        idbf_path: the barrier checkpoint the filter uses.
        filter_options: the filter's run-time settings (``env_filter_config``'s keywords: ``b0``, ``alpha``,
            ``ood``, ``memory_frames``, ...; absent: the checkpoint's).
        starts: env resets per reference (seeds ``seed .. seed + starts * references - 1``).
        lookaheads: the horizon after the warm-up, in the barrier's look-aheads (``contrastive_steps``).
        random_walks: random-walk references.
        walk_persistence: ``p`` of the random walks (per step).
        seed: of the resets and the walks.
        warmup_steps: pi_ref steps before the reference takes over (``None``: the filter's memory or settle
            steps, whichever is longer).
    """

    env: str
    idbf_path: str
    filter_options: dict = field(default_factory=dict)
    starts: int = 32
    lookaheads: int = 4
    random_walks: int = 2
    walk_persistence: float = 0.95
    seed: int = 0
    warmup_steps: int | None = None
    units: UnitsMap | None = None


@dataclass(frozen=True)
class UnitsMap:
    """The simulator's units -> those of the barrier's data, ``data = offset + scale * sim`` per entry, for a
    barrier trained on the same task recorded in other units (push in pixels) or with fewer state entries
    (what a robot measures: driving's speed alone): the filter then gets the state and the reference in the
    data's units and its action goes back to the simulator's.

    Attributes:
        action_offset, action_scale: ``(m,)`` each (a negative scale flips an axis).
        state_offset, state_scale: ``(s,)`` each, of ``observation.state`` (after ``state_indices``).
        state_indices: the simulator's state entries the data keeps, in order (``None``: all; empty: the
            data has no ``observation.state``).
    """

    action_offset: tuple[float, ...]
    action_scale: tuple[float, ...]
    state_offset: tuple[float, ...]
    state_scale: tuple[float, ...]
    state_indices: tuple[int, ...] | None = None

    @classmethod
    def keep_state(cls, action_dim: int, state_indices: tuple[int, ...]) -> UnitsMap:
        """Units unchanged, the state cut to the entries ``state_indices``."""
        ones, zeros = (1.0,) * len(state_indices), (0.0,) * len(state_indices)
        return cls((0.0,) * action_dim, (1.0,) * action_dim, zeros, ones, tuple(state_indices))

    def action_to_data(self, u: torch.Tensor) -> torch.Tensor:
        return torch.tensor(self.action_offset) + torch.tensor(self.action_scale) * u

    def action_to_sim(self, u: torch.Tensor) -> torch.Tensor:
        return (u - torch.tensor(self.action_offset)) / torch.tensor(self.action_scale)

    @property
    def changes_actions(self) -> bool:
        """True when the data's actions are in other units than the simulator's."""
        return any(o != 0.0 for o in self.action_offset) or any(c != 1.0 for c in self.action_scale)

    @property
    def drops_state(self) -> bool:
        """True when the data records no ``observation.state``."""
        return self.state_indices is not None and len(self.state_indices) == 0

    def state_to_data(self, state: torch.Tensor) -> torch.Tensor:
        """``(..., s_sim)`` -> ``(..., s_data)``."""
        if self.state_indices is not None:
            state = state[..., list(self.state_indices)]
        return torch.tensor(self.state_offset) + torch.tensor(self.state_scale) * state

    def box_to_data(self, low, high) -> tuple[list[float], list[float]]:
        """The simulator's action box ``(m,)`` bounds in the data's units."""
        a = self.action_to_data(torch.tensor(low, dtype=torch.float32))
        b = self.action_to_data(torch.tensor(high, dtype=torch.float32))
        return torch.minimum(a, b).tolist(), torch.maximum(a, b).tolist()


def kept_state_units(env: str, names: list[str], idbf) -> UnitsMap:
    """``UnitsMap`` that cuts ``env``'s state to the entries ``names`` the barrier ``idbf`` was trained on.

    Raises:
        ValueError: (one line) a name ``env``'s state does not have, or a checkpoint of another state size.
    """
    from idbf_lr.envs import get_env_spec

    spec = get_env_spec(env)
    missing = [name for name in names if name not in spec.state_names]
    if missing:
        raise ValueError(f"env {env}'s state has no entries {missing}: it has {list(spec.state_names)}")
    feature = (idbf.config.input_features or {}).get("observation.state")
    trained = 0 if feature is None else int(feature.shape[0])
    if trained != len(names):
        raise ValueError(
            f"the barrier was trained on a {trained}-D observation.state, --keep-state names {names}"
        )
    return UnitsMap.keep_state(spec.action_dim, tuple(spec.state_names.index(name) for name in names))


class InDataUnits:
    """A filtered policy trained in the data's units, stepped in the simulator's (``UnitsMap``)."""

    def __init__(self, policy, units: UnitsMap, state_key: str = "observation.state") -> None:
        self.policy, self.units, self.state_key = policy, units, state_key

    @property
    def last_diagnostics(self):
        return getattr(self.policy, "last_diagnostics", None)

    def reset(self) -> None:
        self.policy.reset()

    def select_action(self, batch: dict) -> torch.Tensor:
        batch = dict(batch)
        if self.state_key in batch and self.units.drops_state:
            del batch[self.state_key]
        elif self.state_key in batch:
            batch[self.state_key] = self.units.state_to_data(batch[self.state_key].float())
        return self.units.action_to_sim(self.policy.select_action(batch).float())


class ScheduledReference:
    """``select_action(batch) -> (E, m)``: pi_ref for ``warmup`` steps, then episode ``i`` follows reference
    ``i // starts`` (a corner held, then the random walks). Called once per env step."""

    def __init__(self, pi_ref, corners: np.ndarray, walks: int, starts: int, warmup: int, config) -> None:
        self.pi_ref, self.corners, self.walks, self.starts, self.warmup = (
            pi_ref,
            corners,
            walks,
            starts,
            warmup,
        )
        low, high = corners.min(axis=0), corners.max(axis=0)
        self.centre, self.half = 0.5 * (low + high), 0.5 * (high - low)
        self.persistence = float(config.walk_persistence)
        self.seed = int(config.seed) + 1
        self.last: torch.Tensor | None = None
        self.reset()

    def reset(self) -> None:
        self.step = 0
        self.generator = np.random.default_rng(self.seed)
        self.walk_state = self.generator.uniform(-1, 1, (self.walks * self.starts, self.corners.shape[1]))

    def select_action(self, batch: dict) -> torch.Tensor:
        if self.step < self.warmup:
            u = torch.as_tensor(self.pi_ref.select_action(batch), dtype=torch.float32)
        else:
            p = self.persistence
            noise = self.generator.standard_normal(self.walk_state.shape)
            self.walk_state = np.clip(p * self.walk_state + (1 - p**2) ** 0.5 * noise, -1, 1)
            held = np.repeat(self.corners, self.starts, axis=0)
            u = torch.from_numpy(np.concatenate([held, self.centre + self.half * self.walk_state])).float()
        self.step += 1
        self.last = u
        return u


class _Replay:
    """The unfiltered policy: the action the reference gave at this step."""

    def __init__(self, reference: ScheduledReference) -> None:
        self.reference = reference

    def reset(self) -> None:
        pass

    def select_action(self, batch: dict) -> torch.Tensor:
        return self.reference.last


def sim_reference_exits(config: SimReferenceConfig, progress: bool = False) -> dict[str, Any]:
    """Every reference from ``config.starts`` resets, filtered and unfiltered, judged by the simulator.

    Returns:
        ``{"horizon_steps", "warmup_steps", "references": {name: {"exit_rate_unfiltered",
        "exit_rate_filtered"}}, "exit_rate_unfiltered", "exit_rate_filtered"}``; the names are the imagined
        loop's (``corner_<i>``, ``random_walk_<i>``).
    """
    from idbf_lr.envs import get_env_spec
    from idbf_lr.eval.checkpoints import load_for_env
    from idbf_lr.eval.evaluate import env_filter_config, reference_policy
    from idbf_lr.eval.rollout import run_rollouts
    from idbf_lr.filters.barrier_filter import make_idbf_filter
    from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy
    from idbf_lr.policies.loading import load_policy

    spec = get_env_spec(config.env)
    if config.units is not None and config.units.state_indices is not None:
        idbf = load_policy(config.idbf_path, "idbf", processors=False).policy
    else:
        idbf = load_for_env(config.idbf_path, "idbf", config.env, processors=False).policy
    corners = box_corners(np.asarray(spec.action_low), np.asarray(spec.action_high))
    names = [f"corner_{i}" for i in range(len(corners))] + [
        f"random_walk_{i}" for i in range(config.random_walks)
    ]
    horizon = max(1, int(idbf.config.contrastive_steps)) * max(1, int(config.lookaheads))
    filter_config = env_filter_config(config.env, **config.filter_options)
    units = config.units
    if units is not None:
        low, high = units.box_to_data(spec.action_low, spec.action_high)
        filter_config = dataclasses.replace(filter_config, action_low=low, action_high=high)
        held = np.isnan(np.asarray(filter_config.fallback.action or (), dtype=float))
        if units.changes_actions and (
            (filter_config.fallback.mode == "constant" and not held.all())
            or filter_config.fallback.mode == "zero"
        ):
            raise ValueError(
                "UnitsMap: a zero or constant fallback means another action in other units; hold (NaN), "
                "'ascent', 'data' or 'reference_clipped'"
            )
    warmup = config.warmup_steps
    if warmup is None:
        action_filter = make_idbf_filter(idbf, filter_config)
        warmup = max(int(action_filter.memory_frames), int(action_filter.settle_steps), 1)
    exits = {}
    for filtered in (False, True):
        reference = ScheduledReference(
            reference_policy(config.env), corners, config.random_walks, config.starts, warmup, config
        )
        if not filtered:
            policy = _Replay(reference)
        elif units is None:
            policy = SafetyFilteredPolicy.from_barrier_model(
                lambda batch, ref=reference: ref.last, idbf, filter_config
            )
        else:
            policy = InDataUnits(
                SafetyFilteredPolicy.from_barrier_model(
                    lambda batch, ref=reference: units.action_to_data(ref.last), idbf, filter_config
                ),
                units,
            )
        episodes = len(names) * config.starts
        log = run_rollouts(
            config.env,
            policy,
            reference,
            episodes,
            seed=config.seed,
            episode_steps=warmup + horizon,
            batch_size=episodes,
            progress=progress,
        )
        exits[filtered] = log.collision[:, warmup:].any(axis=1)
    per_reference = {}
    for r, name in enumerate(names):
        rows = slice(r * config.starts, (r + 1) * config.starts)
        per_reference[name] = {
            "exit_rate_unfiltered": float(exits[False][rows].mean()),
            "exit_rate_filtered": float(exits[True][rows].mean()),
        }
    return {
        "horizon_steps": horizon,
        "warmup_steps": warmup,
        "starts": config.starts,
        "references": per_reference,
        "exit_rate_unfiltered": float(exits[False].mean()),
        "exit_rate_filtered": float(exits[True].mean()),
    }
