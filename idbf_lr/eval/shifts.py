"""Distribution shifts for closed-loop evaluation: what changes between the demonstrations and the test.

Data flow: checkpoint -> filter -> **shifted env** -> logs. Every method of an evaluation runs in the same
shifted episodes (``run_rollouts(shifts=...)``); a shift is a gymnasium wrapper around each sub-env of the
vector env (``Shifts.wrap``), or the episode length, so neither the policies nor the filter know about it:

- ``actuator_bias=B``: ``B`` (one value per action dimension, or one for all) is added to the commanded
  action AFTER the filter, before the env (an actuator that pulls to one side; ``ActuatorBias``). The env
  clips the biased action to its box as it clips any action.
- ``observation_noise=S``: Gaussian noise of std ``S`` in ``[0, 1]`` image units on the image every policy
  and filter sees, clipped to ``[0, 1]`` and stored back as uint8 (``ObservationNoise``); the env's state
  and physics are untouched. The noise of episode ``i`` is seeded from its reset seed, so every method
  sees the same noise.
- ``start_shift=D`` / ``goal_shift=D``: ``D`` is added to the start (goal) the env draws for the episode
  (``ResetShift``: the env is reset once to draw it, then again with ``reset(options=...)`` pinning the
  shifted value and what else it drew, so the rest of the episode stays as it was; push re-lays its objects
  around a shifted start, and keeps them where only the goal moves). Coordinates and units per env are ``START_COORDINATES`` / ``GOAL_COORDINATES``
  (nav, push: x, y in metres; driving: x, y, heading, speed; road: s, d, e, v, r); a single value shifts
  every coordinate where they share one unit. Shifted positions are clipped to where the robot can be
  (nav: the room; push: inside the walls).
- ``horizon=T``: episodes of ``T`` steps (the demonstrations' are shorter than the evaluation's already;
  a longer episode tests drift).

``--shift NAME[=VALUE]`` (repeatable) is parsed by ``parse_shifts``; a name without value takes
``DEFAULT_VALUES`` where one exists. Unknown names, a bias of the wrong length or a shift the env cannot
take are one-line ``ValueError``s (``Shifts.check``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np

SHIFT_NAMES = ("actuator_bias", "observation_noise", "start_shift", "goal_shift", "horizon")
DEFAULT_VALUES = {"observation_noise": 0.05}  # a name given without a value; horizon: twice the env's
NOISE_STREAM = 0x5EED  # mixed into each episode's reset seed for the observation noise


@dataclass(frozen=True)
class ResetCoordinates:
    """What ``reset(options=...)`` of one env pins, for one kind of shift.

    Attributes:
        option: the reset option (``"state"`` or ``"goal"``).
        info_key: the ``info`` key the env reports the drawn value under (same layout as the option).
        names: the coordinates, with their units, e.g. ``("x m", "y m")``.
        low, high: clip the shifted value to these bounds (``None``: no clipping).
    """

    option: str
    info_key: str
    names: tuple[str, ...]
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None

    @property
    def one_unit(self) -> bool:
        """Every coordinate has the same unit: a single value may shift them all."""
        return len({name.split(" ", 1)[-1] for name in self.names}) == 1


# m, PushGeometry().reach: where the robot's centre can be inside the walls (kept here, so that the CLI checks a
# --shift without importing the simulators; tests/eval/test_shifts.py holds it to the geometry)
_PUSH_REACH = 0.93
START_COORDINATES: dict[str, ResetCoordinates] = {
    "nav": ResetCoordinates("state", "state", ("x m", "y m"), (0.0, 0.0), (10.0, 10.0)),
    "push": ResetCoordinates("state", "state", ("x m", "y m"), (-_PUSH_REACH,) * 2, (_PUSH_REACH,) * 2),
    "driving": ResetCoordinates("state", "state", ("x m", "y m", "heading rad", "speed m/s")),
    "road": ResetCoordinates("state", "state", ("s m", "d m", "e rad", "v m/s", "r rad/s")),
}
GOAL_COORDINATES: dict[str, ResetCoordinates] = {
    "nav": ResetCoordinates("goal", "goal", ("x m", "y m")),
    "push": ResetCoordinates("goal", "goal", ("x m", "y m"), (-_PUSH_REACH,) * 2, (_PUSH_REACH,) * 2),
}
# What else a reset draws after the start, kept where the start is not shifted (push's objects are laid out
# around the start: a shifted start gets a fresh layout).
LAYOUT_COORDINATES: dict[str, ResetCoordinates] = {
    "push": ResetCoordinates("objects", "objects", ("x m", "y m", "angle rad")),
}


@dataclass(frozen=True)
class Shifts:
    """The shifts of one evaluation (``None``: that shift is off); see the module docstring.

    Attributes:
        actuator_bias: ``(m,)`` or one value, env action units, added after the filter.
        observation_noise: std of the image noise, ``[0, 1]`` image units.
        start_shift, goal_shift: added to the drawn start / goal, the env's coordinates (``START_COORDINATES``).
        horizon: steps per episode.
    """

    actuator_bias: tuple[float, ...] | None = None
    observation_noise: float | None = None
    start_shift: tuple[float, ...] | None = None
    goal_shift: tuple[float, ...] | None = None
    horizon: int | None = None

    @property
    def active(self) -> bool:
        """Any shift is on."""
        return any(getattr(self, f.name) is not None for f in fields(self))

    @property
    def wraps_env(self) -> bool:
        """A shift needs a wrapper around the sub-envs (all but ``horizon``)."""
        return any(getattr(self, name) is not None for name in SHIFT_NAMES if name != "horizon")

    def describe(self) -> str:
        """``"actuator_bias=0.3,0 observation_noise=0.05"``; ``"none"`` when no shift is on."""
        parts = []
        for name in SHIFT_NAMES:
            value = getattr(self, name)
            if value is not None:
                text = ",".join(f"{v:g}" for v in value) if isinstance(value, tuple) else f"{value:g}"
                parts.append(f"{name}={text}")
        return " ".join(parts) or "none"

    def check(self, env: str, action_dim: int) -> None:
        """One-line ``ValueError`` when ``env`` (with ``action_dim`` action dimensions) cannot take a shift."""
        if self.actuator_bias is not None and len(self.actuator_bias) not in (1, action_dim):
            raise ValueError(
                f"actuator_bias has {len(self.actuator_bias)} values, env {env} has {action_dim} action "
                f"dimensions: give {action_dim} values or one for all"
            )
        for name, table in (("start_shift", START_COORDINATES), ("goal_shift", GOAL_COORDINATES)):
            value = getattr(self, name)
            if value is not None:
                _coordinates(name, table, env, value)

    def wrap(self, env: gym.Env, env_name: str) -> gym.Env:
        """``env`` (one sub-env) inside the wrappers of the shifts that are on: the reset shifts innermost,
        then the observation noise, then the actuator bias (outermost: it sees the filter's action)."""
        if self.start_shift is not None or self.goal_shift is not None:
            offsets = {}
            for name, table in (("start_shift", START_COORDINATES), ("goal_shift", GOAL_COORDINATES)):
                value = getattr(self, name)
                if value is not None:
                    offsets[name] = _coordinates(name, table, env_name, value)
            layout = LAYOUT_COORDINATES.get(env_name) if self.start_shift is None else None
            pinned = [
                c for c in (START_COORDINATES.get(env_name), GOAL_COORDINATES.get(env_name), layout) if c
            ]
            env = ResetShift(env, list(offsets.values()), pinned)
        if self.observation_noise is not None:
            env = ObservationNoise(env, self.observation_noise)
        if self.actuator_bias is not None:
            env = ActuatorBias(env, self.actuator_bias)
        return env


def _coordinates(
    name: str, table: dict[str, ResetCoordinates], env: str, value: tuple[float, ...]
) -> tuple[ResetCoordinates, np.ndarray]:
    """The env's coordinates for shift ``name`` and the offset ``(k,)`` to add (one-line errors)."""
    coordinates = table.get(env)
    if coordinates is None:
        what = "start" if name == "start_shift" else "goal"
        raise ValueError(
            f"{name}: env {env} has no {what} its reset can pin ({name} works on {', '.join(table)})"
        )
    k = len(coordinates.names)
    if len(value) == 1 and coordinates.one_unit:
        return coordinates, np.full(k, value[0], dtype=np.float64)
    if len(value) != k:
        single = " or one for all" if coordinates.one_unit else ""
        raise ValueError(
            f"{name} has {len(value)} values, env {env}'s {coordinates.option} has {k} "
            f"({', '.join(coordinates.names)}): give {k}{single}"
        )
    return coordinates, np.asarray(value, dtype=np.float64)


def parse_shift(text: str) -> tuple[str, tuple[float, ...] | float | int]:
    """``"NAME[=VALUE]"`` -> (name, value): a vector ``"0.3,0"`` (brackets allowed) or one number.

    Raises:
        ValueError: (one line) an unknown name, a missing value without default, a value that is no number.
    """
    name, sep, raw = text.partition("=")
    name = name.strip()
    if name not in SHIFT_NAMES:
        raise ValueError(f"unknown shift {name!r}: choose from {', '.join(SHIFT_NAMES)}")
    if not sep:
        if name == "horizon":
            return name, 0  # 0: twice the env's evaluation episode, resolved by ``resolve_horizon``
        if name not in DEFAULT_VALUES:
            raise ValueError(f"shift {name} needs a value: --shift {name}=VALUE")
        return name, DEFAULT_VALUES[name]
    try:
        values = tuple(float(v) for v in raw.strip().strip("[]()").split(",") if v.strip())
    except ValueError:
        raise ValueError(
            f"shift {name} takes numbers (e.g. {name}=0.3 or {name}=0.3,0), got {raw!r}"
        ) from None
    if not values or not np.all(np.isfinite(values)):
        raise ValueError(f"shift {name} takes finite numbers, got {raw!r}")
    if name in ("observation_noise", "horizon"):
        if len(values) != 1:
            raise ValueError(f"shift {name} takes one number, got {raw!r}")
        if name == "horizon":
            if values[0] < 1 or values[0] != int(values[0]):
                raise ValueError(f"shift horizon takes a positive number of steps, got {raw!r}")
            return name, int(values[0])
        if values[0] < 0:
            raise ValueError(f"shift observation_noise takes a std >= 0, got {raw!r}")
        return name, values[0]
    return name, values


def parse_shifts(texts: list[str] | tuple[str, ...] | None, env: str | None = None) -> Shifts:
    """``["actuator_bias=0.3,0", "horizon=500"]`` -> ``Shifts`` (a name given twice: one-line error).
    ``env``: resolves a bare ``horizon`` (twice the env's evaluation episode) and checks every shift against
    the env (``Shifts.check``)."""
    values: dict = {}
    for text in texts or ():
        name, value = parse_shift(text)
        if name in values:
            raise ValueError(f"shift {name} given twice: give each shift once")
        values[name] = value
    shifts = Shifts(**values)
    if env is not None:
        from idbf_lr.envs.spec import get_env_spec

        spec = get_env_spec(env)
        if shifts.horizon == 0:
            shifts = Shifts(**{**values, "horizon": 2 * spec.eval_episode_steps})
        shifts.check(env, spec.action_dim)
    elif shifts.horizon == 0:
        raise ValueError(
            "a bare horizon shift needs the env to know its episode length: --shift horizon=STEPS"
        )
    return shifts


class ActuatorBias(gym.ActionWrapper):
    """Adds ``bias`` (``(m,)`` or one value, env action units) to every action before the env steps.

    ``last_action``: the biased action of the latest step, ``(m,)`` float32 (before the env's own clip).
    """

    def __init__(self, env: gym.Env, bias: tuple[float, ...] | np.ndarray) -> None:
        super().__init__(env)
        self.bias = np.asarray(bias, dtype=np.float32).reshape(-1)
        self.last_action: np.ndarray | None = None

    def action(self, action: np.ndarray) -> np.ndarray:
        self.last_action = np.asarray(action, dtype=np.float32) + self.bias
        return self.last_action


class ObservationNoise(gym.ObservationWrapper):
    """Gaussian noise of std ``std`` (``[0, 1]`` image units) on the ``pixels`` every policy sees, clipped
    to ``[0, 1]`` and rounded back to uint8; seeded at each seeded reset from ``(NOISE_STREAM, seed)``."""

    def __init__(self, env: gym.Env, std: float, key: str = "pixels") -> None:
        super().__init__(env)
        self.std, self.key = float(std), key
        self.rng = np.random.default_rng(NOISE_STREAM)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = np.random.default_rng([NOISE_STREAM, int(seed)])
        return super().reset(seed=seed, options=options)

    def observation(self, observation: dict) -> dict:
        image = observation[self.key].astype(np.float32) / 255.0
        noisy = np.clip(image + self.rng.normal(0.0, self.std, image.shape), 0.0, 1.0)
        return {**observation, self.key: np.rint(noisy * 255.0).astype(np.uint8)}


class ResetShift(gym.Wrapper):
    """Each reset draws the episode as the env would, then resets again (same seed) with the drawn values
    of ``pinned`` (each ``ResetCoordinates``) as reset options, ``offsets`` added (clipped to their bounds).

    ``offsets``: ``(coordinates, (k,) offset)`` pairs; ``pinned``: every value the env draws that the
    second reset must keep (a start and a goal), so only the shifted ones change.
    """

    def __init__(
        self,
        env: gym.Env,
        offsets: list[tuple[ResetCoordinates, np.ndarray]],
        pinned: list[ResetCoordinates],
    ) -> None:
        super().__init__(env)
        self.offsets, self.pinned = offsets, pinned

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        _, info = self.env.reset(seed=seed, options=options)
        pins = {c.option: np.asarray(info[c.info_key], dtype=np.float64).copy() for c in self.pinned}
        for coordinates, offset in self.offsets:
            value = pins[coordinates.option][: len(offset)] + offset
            if coordinates.low is not None:
                value = np.clip(value, coordinates.low, coordinates.high)
            pins[coordinates.option][: len(offset)] = value
        return self.env.reset(seed=seed, options={**(options or {}), **pins})


def resolve_episode_steps(shifts: Shifts, episode_steps: int | None) -> int | None:
    """The episode length: the ``horizon`` shift's, else ``episode_steps`` (``None``: the env's default).

    Raises:
        ValueError: both are given and differ (one line).
    """
    if shifts.horizon is None:
        return episode_steps
    if episode_steps is not None and episode_steps != shifts.horizon:
        raise ValueError(
            f"--steps {episode_steps} and --shift horizon={shifts.horizon} both set the episode length: give one"
        )
    return shifts.horizon


__all__ = [
    "DEFAULT_VALUES",
    "GOAL_COORDINATES",
    "LAYOUT_COORDINATES",
    "SHIFT_NAMES",
    "START_COORDINATES",
    "ActuatorBias",
    "ObservationNoise",
    "ResetCoordinates",
    "ResetShift",
    "Shifts",
    "parse_shift",
    "parse_shifts",
    "resolve_episode_steps",
]
