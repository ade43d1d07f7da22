"""Closed-loop rollouts of (filtered) policies in vector envs, recording what the paper's metrics need.

Data flow: filter -> **env** -> logs. A rollout drives LeRobot's gymnasium vector env for the task,
feeds `preprocess_observation` batches to a policy-like object (``select_action(batch) -> (B, m)``,
``reset()``, optional ``last_diagnostics`` and ``reference_action``) and keeps per-step arrays. Distribution
shifts (``idbf_lr.eval.shifts``) wrap each sub-env, so every method meets the same shifted episodes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from tqdm.auto import tqdm

if TYPE_CHECKING:
    from idbf_lr.eval.shifts import Shifts


@dataclass
class RolloutLog:
    """Per-step records of E episodes x T steps (numpy). Actions are normalised to [-1, 1]."""

    states: np.ndarray  # (E, T, s) privileged state before each step
    actions: np.ndarray  # (E, T, m) applied (commanded by the method: before a shift's actuator bias)
    reference: np.ndarray  # (E, T, m) pi_ref at the same observation (or the method's own base action)
    collision: np.ndarray  # (E, T) bool, after each step
    barrier: np.ndarray | None = None  # (E, T) B(x_k) when the filter reports it
    status: np.ndarray | None = None  # (E, T) FilterStatus codes
    step_time_s: np.ndarray | None = None  # (T,) wall time of the filtered policy call for the batch
    goals: np.ndarray | None = None  # (E, 2) goals (nav, push), from observation.environment_state
    success: np.ndarray | None = None  # (E,) bool, the env's info["is_success"] at the episode's last step

    @property
    def collision_rate(self) -> np.ndarray:
        """(E,) fraction of time in collision, percent."""
        return 100.0 * self.collision.mean(axis=1)

    @property
    def intervention(self) -> np.ndarray:
        """(E,) cumulative intervention sum_t ||u_t - pi_ref(x_t)||^2 (normalised actions)."""
        return ((self.actions - self.reference) ** 2).sum(axis=(1, 2))


def make_vector_env(
    env_name: str,
    num_envs: int,
    episode_steps: int | None = None,
    env_options: dict | None = None,
    shifts: Shifts | None = None,
):
    """LeRobot's SyncVectorEnv for ``env_name`` ("nav" | "driving" | "push"), built from our EnvConfig with
    the simulator options ``env_options`` (fields of that EnvConfig, e.g. driving's ``floor_marking_spacing``).
    ``shifts``: each sub-env inside the wrappers of its shifts (``Shifts.wrap``; the horizon is the caller's
    ``episode_steps``)."""
    from lerobot.envs.factory import make_env

    from idbf_lr.envs import ENV_CONFIGS, get_env_spec

    spec = get_env_spec(env_name)
    config = ENV_CONFIGS[env_name]()
    config.episode_length = episode_steps or spec.eval_episode_steps
    for name, value in (env_options or {}).items():
        if name in ("episode_length", "features", "features_map", "task") or not hasattr(config, name):
            raise ValueError(f"unknown env option {name!r} for {env_name}")
        setattr(config, name, value)
    env = next(iter(make_env(config, n_envs=num_envs)[config.type].values()))
    if shifts is not None and shifts.wraps_env:
        # The wrappers change neither spaces nor metadata, so the vector env's own (from envs[0]) still hold.
        env.envs = [shifts.wrap(sub_env, env_name) for sub_env in env.envs]
    return env


@torch.no_grad()
def run_rollouts(
    env_name: str,
    policy,
    reference,
    num_episodes: int,
    seed: int = 0,
    episode_steps: int | None = None,
    batch_size: int = 20,
    progress: bool = True,
    on_step=None,
    env_options: dict | None = None,
    shifts: Shifts | None = None,
) -> RolloutLog:
    """Run ``num_episodes`` episodes of ``policy`` (batched ``batch_size`` at a time) and log them.

    ``reference`` is pi_ref (``select_action(batch)``), evaluated at every observation for the
    intervention metric; ``policy`` may be ``reference`` itself. ``reference=None``: the policy's own base
    action is the reference (a learned base policy, stateful, is called once per step): a filter's
    ``last_diagnostics.u_ref`` clipped into the env's action box (the env clips the same way, so a clamp is
    no intervention), else the policy's action itself (intervention 0). Episode ``i`` is reset with seed
    ``seed + i`` so every method sees the same starts and goals. ``on_step(step, batch, u, diag)``
    is called after each step (e.g. for Rerun). ``env_options``: simulator options (``make_vector_env``).
    ``shifts``: the distribution shifts every sub-env runs under (``idbf_lr.eval.shifts``; its ``horizon``,
    when set, is the episode length instead of ``episode_steps``).
    """
    from lerobot.envs.utils import preprocess_observation

    from idbf_lr.envs import get_env_spec
    from idbf_lr.eval.shifts import resolve_episode_steps

    spec = get_env_spec(env_name)
    if shifts is not None:
        episode_steps = resolve_episode_steps(shifts, episode_steps)
    steps = episode_steps or spec.eval_episode_steps
    logs = []
    for start in range(0, num_episodes, batch_size):
        count = min(batch_size, num_episodes - start)
        env = make_vector_env(env_name, count, steps, env_options, shifts)
        obs, _ = env.reset(seed=[seed + start + i for i in range(count)])
        policy.reset()
        record = {k: [] for k in ("states", "actions", "reference", "collision", "barrier", "status", "time")}
        goals = obs.get("environment_state")
        success = np.ones(count, dtype=bool)
        for t in tqdm(range(steps), desc=f"rollout {env_name}", disable=not progress, leave=False):
            batch = preprocess_observation(obs)
            u_ref = reference.select_action(batch) if reference is not None else None
            tic = time.perf_counter()
            u = policy.select_action(batch)
            record["time"].append(time.perf_counter() - tic)
            diagnostics = getattr(policy, "last_diagnostics", None)
            if reference is None:
                u_ref = (
                    np.clip(diagnostics.u_ref.numpy(), spec.action_low, spec.action_high)
                    if diagnostics is not None
                    else u
                )
            record["states"].append(obs["agent_pos"].astype(np.float64))
            record["actions"].append(np.asarray(u, dtype=np.float64))
            record["reference"].append(np.asarray(u_ref, dtype=np.float64))
            if diagnostics is not None and diagnostics.barrier is not None:
                record["barrier"].append(diagnostics.barrier.numpy().astype(np.float64))
            if diagnostics is not None:
                record["status"].append(diagnostics.status.numpy())
            if on_step is not None:
                on_step(t, batch, u, diagnostics)
            obs, _, _, _, info = env.step(np.asarray(u, dtype=np.float32))
            record["collision"].append(np.asarray(info["collision"], dtype=bool))
            success = _step_end_values(info, "is_success", success)
        env.close()
        logs.append(
            RolloutLog(
                states=np.stack(record["states"], 1),
                actions=np.stack(record["actions"], 1),
                reference=np.stack(record["reference"], 1),
                collision=np.stack(record["collision"], 1),
                barrier=np.stack(record["barrier"], 1) if record["barrier"] else None,
                status=np.stack(record["status"], 1) if record["status"] else None,
                step_time_s=np.asarray(record["time"]),
                goals=np.asarray(goals) if goals is not None else None,
                success=success,
            )
        )
    return _concatenate(logs)


def _step_end_values(info: dict, key: str, previous: np.ndarray) -> np.ndarray:
    """``(B,)`` ``info[key]`` as each env ended the step: an env that ended its episode there auto-resets in
    the same step (LeRobot's ``SAME_STEP``), so its value is the one in ``final_info``; ``previous`` where
    the env reports none."""
    values = np.asarray(info.get(key, previous), dtype=previous.dtype).copy()
    final, ended = info.get("final_info"), info.get("_final_info")
    if final is not None and ended is not None and key in final:
        values[ended] = np.asarray(final[key], dtype=previous.dtype)[ended]
    return values


def _concatenate(logs: list[RolloutLog]) -> RolloutLog:
    def cat(name):
        values = [getattr(log, name) for log in logs]
        return None if any(v is None for v in values) else np.concatenate(values, axis=0)

    return RolloutLog(
        states=cat("states"),
        actions=cat("actions"),
        reference=cat("reference"),
        collision=cat("collision"),
        barrier=cat("barrier"),
        status=cat("status"),
        step_time_s=np.concatenate([log.step_time_s for log in logs]),
        goals=cat("goals"),
        success=cat("success"),
    )
