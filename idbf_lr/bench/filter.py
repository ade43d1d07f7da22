"""Filter speed against its own networks: per-step latency of one env and batched throughput, each beside
the floor, the same networks run bare at the same batch, measured in the same run.

Data flow: checkpoint + rendered observations -> timings. A single env is fed safe demonstrator episodes
frame by frame (as in a rollout: the recursive latent and the finite memory follow a real trajectory; the
filter is reset at each episode's start), batches are real renders of random robot states; the reference
action is uniform in the box, so the QP acts on a good share of the steps.

The floor (``BareNetworks``) is the encoder ``E(I_k, x_{k-1}, u_{k-1})`` (one recursion), ``B``, ``dB/dx``,
``f`` and ``g`` at the filter's batch and nothing else, as one frozen TorchScript graph (the fastest way
this project runs them; ``_eager``: plain module calls). A checkpoint with a finite latent memory also gets
the memory floor: the same networks with the ``K`` copies of the recursion the filter runs. Every timed
call alternates with the others (one floor call, one call of each filter, next observation), so a
machine that gets busier slows all of them alike and the ratios stay readable; absolute times are not.

The bench also counts which step of the QP answered each env (``QPSolver``: none needed, the half-space
projection in closed form, PIQP, the box closed form, not needed because the env falls back, the box faces
held in closed form) and times a batch of imagined rollouts as the trust report's closed-loop check runs them
(``LatentWorld``: the filter on the world model's latents, ``IDBFQPFilter.filter_latents``, each step's latent
predicted under the applied action) against the same rollouts unfiltered.

Whole chunks (issue 35): ``SafetyFilteredPolicy.predict_action_chunk`` of a 10-action chunk (one filter step on
the observation, then nine imagined steps: the world model's step and ``filter_latents``) beside ten single
filtered steps (``select_action`` on ten consecutive frames), the same reference actions, alternating, in the
same run (``benchmark_chunks``); the base policy is a replay of precomputed actions, so neither side pays for
a network of its own.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from idbf_lr.filters.bare_networks import floor_call
from idbf_lr.filters.outcome import QPSolver

# What issues 24 and 34 ask of the filter (one thread); the bench reports, it does not judge. A finite memory's
# batch target is against its memory floor (the bare networks with the K copies of the recursion).
TARGETS = {"single_env_over_floor_p50": ("<=", 1.3), "piqp_over_floor_throughput_batch64": (">=", 0.9)}
MEMORY_TARGETS = {
    "single_env_over_floor_p50": ("<=", 1.3),
    "piqp_over_memory_floor_throughput_batch64": (">=", 0.85),
}
# The observer of B's rate timed beside the paper's filter (docs/filtering.md, "A disturbance the world model
# does not know"), at the gain the learned-policy results use.
OBSERVER_GAIN = 0.3
# Issue 35: a 10-action chunk through predict_action_chunk against ten single filtered steps.
CHUNK_TARGETS = {"chunk_over_single_steps_p50": ("<=", 1.5)}


def solver_shares(counts: np.ndarray) -> dict[str, float]:
    """``{QPSolver name: share of the envs it answered}`` from ``(len(QPSolver),)`` counts."""
    total = max(int(counts.sum()), 1)
    return {solver.name.lower(): float(counts[solver]) / total for solver in QPSolver}


def median_ratio(floor_blocks: list[float], blocks: list[float]) -> float:
    """Throughput over the floor's: the median over the rounds of a round's floor block time over its block time
    (the same calls per block)."""
    return float(np.median(np.asarray(floor_blocks) / np.asarray(blocks)))


def count_solvers(answers: list) -> np.ndarray:
    """``(len(QPSolver),)`` counts of the ``solver`` codes over a list of ``FilterDiagnostics`` or ``QPResult``."""
    codes = np.concatenate([np.asarray(answer.solver) for answer in answers])
    return np.bincount(codes, minlength=len(QPSolver))


def benchmark_filter(
    policy_path: str,
    env_name: str = "nav",
    steps: int = 300,
    batch_sizes=(1, 64, 1024),
    seed: int = 0,
    imagined_steps: int = 20,
    chunk_length: int = 10,
) -> dict:
    """Timings of ``IDBFQPFilter`` with the checkpoint at ``policy_path`` beside its bare networks, one thread.

    Returns a flat dict: per-step p50/p99 (ms) of the traced filter (no suffix), the eager one (``_eager``),
    the traced one without its out-of-distribution checks (``_no_ood``) and with the observer of B's rate
    (``_observer``, gain ``OBSERVER_GAIN``; ``observer_over_paper_p50`` its p50 over the default's); the floors
    (``floor_*``); the ratios ``single_env_over_floor_p50`` (filter p50 / floor p50; ``_p10`` the same from the 10th
    percentiles, less disturbed by other processes), ``single_env_overhead_ms_p50`` (median
    of the paired per-step differences), ``{piqp,closed_form}_over_floor_throughput_batch{B}`` (filter
    env-steps/s / floor env-steps/s, the median over 10 rounds of alternating blocks, ``median_ratio``); the
    QP's share; ``{piqp,closed_form}_solver_share_batch{B}`` and
    ``single_env_solver_share`` (``solver_shares``); ``imagined_rollouts`` (``benchmark_imagined_rollouts``,
    ``imagined_steps`` steps; 0: none); ``chunks`` (``benchmark_chunks``: ``max(2, steps // 5)`` chunks of
    ``chunk_length`` actions; 0: none) and its ``chunk_over_single_steps_p50``; ``targets`` (issues 24, 34 and
    35) with the measured values.
    """
    from idbf_lr.data.demonstrators import safe_episode_observations, safe_observation_batch
    from idbf_lr.envs.spec import get_env_spec
    from idbf_lr.filters.barrier_filter import IDBFQPFilter
    from idbf_lr.filters.outcome import OneEnvDiagnostics, OutOfDistributionConfig, falls_back
    from idbf_lr.filters.qp import QPConfig
    from idbf_lr.policies.loading import load_policy

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = load_policy(policy_path, "idbf", processors=False).policy
        spec = get_env_spec(env_name)
        low, high = list(spec.action_low), list(spec.action_high)
        pool_size = 64
        observations = safe_observation_batch(env_name, pool_size, seed)
        episode_steps = 100
        episodes = safe_episode_observations(env_name, -(-steps // episode_steps), episode_steps, seed)
        proprio = bool(getattr(model, "uses_proprio", False))
        m = model.action_dim

        def pool(index) -> dict[str, torch.Tensor]:
            """The observations at ``index`` (a slice or an index tensor), image and state."""
            return {key: value[index] for key, value in observations.items()}

        def floors(batch: dict[str, torch.Tensor], copies: int) -> dict:
            """The floor callables at this batch: traced, eager and (with a finite memory) the memory's."""
            image, state = batch["observation.image"], batch["observation.state"] if proprio else None
            out = {
                "floor": floor_call(model, image, state, 1, trace=True),
                "floor_eager": floor_call(model, image, state, 1, trace=False),
            }
            if copies > 1:
                out["floor_memory"] = floor_call(model, image, state, copies, trace=True)
            return out

        generator = torch.Generator().manual_seed(seed)
        first = IDBFQPFilter(model, low, high)
        copies = first.latent.copies
        # The configuration a rollout uses: the checkpoint's alpha and shipped run-time margin b0.
        result: dict = {
            "env": env_name,
            "policy": str(policy_path),
            "threads": 1,
            "b0": model.filter_margin,
            "memory_frames": first.memory_frames,
            "latent_copies": copies,
            "traced": first.traced_step is not None,
        }

        # Single env: traced (the default) and eager filters, the traced one without its
        # out-of-distribution checks, the one with the observer of B's rate, and the floors, one call of each
        # per observation in turn.
        filters = {
            "": first,
            "_eager": IDBFQPFilter(model, low, high, trace=False),
            "_no_ood": IDBFQPFilter(model, low, high, ood=OutOfDistributionConfig.off()),
            "_observer": IDBFQPFilter(model, low, high, disturbance_gain=OBSERVER_GAIN),
        }
        for flt in filters.values():  # warm up (traces batch size 1)
            flt.filter(pool(slice(0, 1)), torch.zeros(1, m))
            flt.reset()
        floor_calls = floors(pool(slice(0, 1)), copies)
        times = {name: [] for name in [*filters, *floor_calls]}
        qp_ms = {name: [] for name in filters}
        projected = dict.fromkeys(filters, 0)
        one_env_path = fallen_back = 0
        single_env_diagnostics = []
        for t in range(steps):
            episode, k = divmod(t, episode_steps)
            if k == 0:
                for flt in filters.values():
                    flt.reset()
            batch = {key: value[k : k + 1] for key, value in episodes[episode].items()}
            image, state = batch["observation.image"], batch["observation.state"] if proprio else None
            u_ref = torch.rand(1, m, generator=generator) * 2 - 1
            for name, call in floor_calls.items():
                tic = time.perf_counter()
                call(image, state)
                times[name].append(1000 * (time.perf_counter() - tic))
            for suffix, flt in filters.items():
                tic = time.perf_counter()
                _, diagnostics = flt.filter(batch, u_ref)
                times[suffix].append(1000 * (time.perf_counter() - tic))
                qp_ms[suffix].append(1000 * diagnostics.solve_time_s)
                projected[suffix] += int(diagnostics.status[0] != 0)
                if not suffix:
                    one_env_path += isinstance(diagnostics, OneEnvDiagnostics)
                    fallen_back += bool(falls_back(diagnostics.status.numpy())[0])
                    single_env_diagnostics.append(diagnostics)
        result["single_env_steps_on_the_one_env_path"] = one_env_path / steps
        result["single_env_steps_with_a_fallback"] = fallen_back / steps
        result["single_env_solver_share"] = solver_shares(count_solvers(single_env_diagnostics))
        for suffix in filters:
            step_ms = np.asarray(times[suffix])
            result[f"single_env_step_ms_p50{suffix}"] = float(np.percentile(step_ms, 50))
            result[f"single_env_step_ms_p99{suffix}"] = float(np.percentile(step_ms, 99))
            result[f"single_env_qp_ms_p50{suffix}"] = float(np.percentile(qp_ms[suffix], 50))
            result[f"qp_share_of_step{suffix}"] = float(np.median(np.asarray(qp_ms[suffix]) / step_ms))
            result[f"single_env_steps_with_active_qp{suffix}"] = projected[suffix] / steps
        for name in floor_calls:
            result[f"{name}_single_env_ms_p50"] = float(np.percentile(times[name], 50))
        # The 10th percentiles: on a shared machine, closer to what an undisturbed step costs.
        result["single_env_step_ms_p10"] = float(np.percentile(times[""], 10))
        result["floor_single_env_ms_p10"] = float(np.percentile(times["floor"], 10))
        result["single_env_over_floor_p10"] = (
            result["single_env_step_ms_p10"] / result["floor_single_env_ms_p10"]
        )
        floor_ms = np.asarray(times["floor"])
        result["single_env_over_floor_p50"] = (
            result["single_env_step_ms_p50"] / result["floor_single_env_ms_p50"]
        )
        result["single_env_overhead_ms_p50"] = float(np.median(np.asarray(times[""]) - floor_ms))
        result["single_env_eager_over_floor_p50"] = (
            result["single_env_step_ms_p50_eager"] / result["floor_single_env_ms_p50"]
        )
        if "floor_memory" in floor_calls:
            result["single_env_over_memory_floor_p50"] = (
                result["single_env_step_ms_p50"] / result["floor_memory_single_env_ms_p50"]
            )
            result["memory_floor_over_floor_p50"] = (
                result["floor_memory_single_env_ms_p50"] / result["floor_single_env_ms_p50"]
            )
        result["floor_eager_over_floor_p50"] = (
            result["floor_eager_single_env_ms_p50"] / result["floor_single_env_ms_p50"]
        )
        result["eager_over_traced_p50"] = (
            result["single_env_step_ms_p50_eager"] / result["single_env_step_ms_p50"]
        )
        result["ood_checks_ms_p50"] = (
            result["single_env_step_ms_p50"] - result["single_env_step_ms_p50_no_ood"]
        )
        result["observer_over_paper_p50"] = (
            result["single_env_step_ms_p50_observer"] / result["single_env_step_ms_p50"]
        )

        # Batched: both QP backends and the floors at each batch size, in alternating blocks; the ratios are
        # the median over the rounds of each round's ratio (a burst of another process slows one block).
        rounds = 10
        for size in batch_sizes:
            batch = pool(torch.randint(pool_size, (size,), generator=generator))
            image, state = batch["observation.image"], batch["observation.state"] if proprio else None
            backends = {
                backend: IDBFQPFilter(model, low, high, qp_config=QPConfig(backend=backend))
                for backend in ("piqp", "closed_form")
            }
            for flt in backends.values():
                flt.filter(batch, torch.zeros(size, m))  # traces this batch size
            size_floors = floors(batch, copies)
            size_floors.pop("floor_eager")
            repeats = max(1, min(20, 700 // size))  # per block
            blocks = {name: [] for name in [*backends, *size_floors]}  # seconds per block, per round
            qp_s = dict.fromkeys(backends, 0.0)
            answered = {backend: [] for backend in backends}
            for _ in range(rounds):
                for name, call in size_floors.items():
                    tic = time.perf_counter()
                    for _ in range(repeats):
                        call(image, state)
                    blocks[name].append(time.perf_counter() - tic)
                for backend, flt in backends.items():
                    u_refs = [torch.rand(size, m, generator=generator) * 2 - 1 for _ in range(repeats)]
                    tic = time.perf_counter()
                    for u_ref in u_refs:
                        _, diagnostics = flt.filter(batch, u_ref)
                        qp_s[backend] += diagnostics.solve_time_s
                        answered[backend].append(diagnostics)  # read after the block
                    blocks[backend].append(time.perf_counter() - tic)
            elapsed = {name: sum(seconds) for name, seconds in blocks.items()}
            rate = {name: size * repeats * rounds / seconds for name, seconds in elapsed.items()}

            result[f"floor_env_steps_per_s_batch{size}"] = rate["floor"]
            if "floor_memory" in rate:
                result[f"floor_memory_env_steps_per_s_batch{size}"] = rate["floor_memory"]
            for backend in backends:
                result[f"{backend}_env_steps_per_s_batch{size}"] = rate[backend]
                result[f"{backend}_qp_share_batch{size}"] = qp_s[backend] / elapsed[backend]
                result[f"{backend}_solver_share_batch{size}"] = solver_shares(
                    count_solvers(answered[backend])
                )
                result[f"{backend}_over_floor_throughput_batch{size}"] = median_ratio(
                    blocks["floor"], blocks[backend]
                )
                # the ratio of the totals, as this bench reported before 2026-12-24
                result[f"{backend}_over_floor_throughput_of_totals_batch{size}"] = (
                    rate[backend] / rate["floor"]
                )
                if "floor_memory" in rate:
                    result[f"{backend}_over_memory_floor_throughput_batch{size}"] = median_ratio(
                        blocks["floor_memory"], blocks[backend]
                    )

        piqp = IDBFQPFilter(model, low, high)
        closed = IDBFQPFilter(model, low, high, qp_config=QPConfig(backend="closed_form"))
        batch = pool(torch.randint(pool_size, (256,), generator=generator))
        u_ref = (torch.rand(256, m, generator=generator) * 2 - 1).double()  # float64 out: compare to 1e-6
        u_piqp, _ = piqp.filter(batch, u_ref)
        u_closed, _ = closed.filter(batch, u_ref)
        result["piqp_vs_closed_form_max_abs_diff"] = float((u_piqp - u_closed).abs().max())
        if imagined_steps:
            result["imagined_rollouts"] = benchmark_imagined_rollouts(
                model, env_name, observations, imagined_steps, seed
            )
        if chunk_length:
            result["chunks"] = benchmark_chunks(
                model, env_name, episodes, max(2, steps // 5), chunk_length, seed
            )
            result["chunk_over_single_steps_p50"] = result["chunks"]["chunk_over_single_steps_p50"]
        targets = {**(MEMORY_TARGETS if copies > 1 else TARGETS), **CHUNK_TARGETS}
        result["targets"] = {
            name: {"target": f"{op} {bound}", "measured": result[name]}
            for name, (op, bound) in targets.items()
            if name in result
        }
        return result
    finally:
        torch.set_num_threads(threads)


def benchmark_imagined_rollouts(
    model,
    env_name: str,
    observations: dict[str, torch.Tensor],
    steps: int = 20,
    seed: int = 0,
    rounds: int = 3,
) -> dict:
    """Env-steps per second of a batch of imagined rollouts as the trust report's closed-loop check runs them
    (``idbf_lr.eval.imagined_loop``): every reference (the box corners, steepest descent of B, two random
    walks) from each of the ``observations``' latents, filtered (``LatentWorld``: ``filter_latents`` then the
    world model's step under the applied action) and unfiltered (the same loop without the filter), in
    alternating blocks of ``steps`` steps, ``rounds`` each. The filter is built as an evaluation builds it
    (``env_filter_config``: the env's box and fallback action, the checkpoint's margin).

    Returns ``rows`` (trajectories per step), ``steps``, ``env_steps_per_s_{filtered,unfiltered}``,
    ``filtered_over_unfiltered``, the filtered steps' ``fallback_share`` and ``solver_share``.
    """
    from idbf_lr.eval.evaluate import env_filter_config
    from idbf_lr.eval.imagined_loop import ImaginedLoopConfig, LatentWorld, ReferenceSet, reference_names
    from idbf_lr.filters.barrier_filter import make_idbf_filter
    from idbf_lr.filters.outcome import falls_back

    action_filter = make_idbf_filter(model, env_filter_config(env_name))
    projections = []  # every QPResult of filter_latents, for the solver shares (read after the timing)
    solve = action_filter.qp.solve

    def recorded_solve(*args, **kwargs):
        projections.append(solve(*args, **kwargs))
        return projections[-1]

    action_filter.qp.solve = recorded_solve
    low = torch.tensor(action_filter.qp.low, dtype=torch.float32)
    high = torch.tensor(action_filter.qp.high, dtype=torch.float32)
    image = observations["observation.image"]
    state = observations["observation.state"] if action_filter.latent.uses_proprio else None
    with torch.no_grad():
        starts = action_filter.latent.encode(image, state)  # each observation's first-frame latent
        action_filter.reset()
        config = ImaginedLoopConfig(starts=len(starts), seed=seed)
        names = reference_names(len(low), config.random_walks)
        references = ReferenceSet(model, low, high, len(starts), config)
        world = LatentWorld(model, action_filter, starts.repeat(len(names), 1))
        elapsed, statuses = {False: 0.0, True: 0.0}, []
        for _ in range(rounds):
            for filtered in (False, True):
                references.restart()
                world.reset()
                tic = time.perf_counter()
                for _ in range(steps):
                    u_ref = references.actions(world.latent(), references.next_walk())
                    statuses.append(world.step(u_ref, filtered)[1])
                elapsed[filtered] += time.perf_counter() - tic
    fallbacks = sum(int(falls_back(status).sum()) for status in statuses if status is not None)
    rows = len(starts) * len(names)
    rate = {filtered: rows * steps * rounds / seconds for filtered, seconds in elapsed.items()}
    return {
        "rows": rows,
        "steps": steps,
        "env_steps_per_s_filtered": rate[True],
        "env_steps_per_s_unfiltered": rate[False],
        "filtered_over_unfiltered": rate[True] / rate[False],
        "fallback_share": fallbacks / (rows * steps * rounds),
        "solver_share": solver_shares(count_solvers(projections)),
    }


class ReplayPolicy:
    """A base policy that replays given actions: ``predict_action_chunk`` the next ``(1, T, m)`` chunk,
    ``select_action`` the next ``(1, m)`` action (no network: the chunk bench times the filter alone)."""

    def __init__(self) -> None:
        self.chunk: torch.Tensor | None = None
        self.actions: list[torch.Tensor] = []

    def predict_action_chunk(self, batch: dict) -> torch.Tensor:
        return self.chunk

    def select_action(self, batch: dict) -> torch.Tensor:
        return self.actions.pop(0)


def benchmark_chunks(
    model,
    env_name: str,
    episodes: list[dict[str, torch.Tensor]],
    chunks: int = 60,
    chunk_length: int = 10,
    seed: int = 0,
) -> dict:
    """A whole chunk against as many single steps, one env, in the same run (issue 35's target).

    For each of ``chunks`` windows of ``chunk_length`` consecutive frames of the safe ``episodes`` and a reference
    chunk uniform in the box: ``predict_action_chunk`` on the window's first frame (``filter_chunk``: one filter
    step, then ``chunk_length - 1`` imagined steps) and ``select_action`` on each of its frames with the same
    actions, one after the other, the order alternating from window to window; each policy is reset at an
    episode's start. Both wrap the checkpoint as ``SafetyFilteredPolicy`` does (the env's box, the checkpoint's
    margin, the default checks; no statistics log, no Rerun) around a ``ReplayPolicy``.

    Returns ``chunk_length``, ``chunks``, ``chunk_ms_p50`` / ``p10``, ``single_steps_ms_p50`` / ``p10`` (the
    ``chunk_length`` steps together), ``chunk_over_single_steps_p50`` (the median over the windows of a window's
    chunk time over its single steps' time) and ``_p10`` (the ratio of the 10th percentiles), and what the filter
    did along the chunks: ``imagined_changed_share`` and ``imagined_fallback_share`` of the actions after the
    first.
    """
    from idbf_lr.envs.spec import get_env_spec
    from idbf_lr.filters.configuration_safety_filtered import SafetyFilteredConfig
    from idbf_lr.filters.live_view import RerunViewConfig
    from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy

    spec = get_env_spec(env_name)
    config = SafetyFilteredConfig(
        action_low=list(spec.action_low),
        action_high=list(spec.action_high),
        log_statistics=False,
        rerun=RerunViewConfig(mode="off"),
    )
    chunked_base, stepped_base = ReplayPolicy(), ReplayPolicy()
    chunked = SafetyFilteredPolicy.from_barrier_model(chunked_base, model, config)
    stepped = SafetyFilteredPolicy.from_barrier_model(stepped_base, model, config)
    low = torch.tensor(config.action_low, dtype=torch.float32)
    high = torch.tensor(config.action_high, dtype=torch.float32)
    generator = torch.Generator().manual_seed(seed + 2)
    windows = [
        (e, k)
        for e, episode in enumerate(episodes)
        for k in range(0, len(episode["observation.image"]) - chunk_length + 1, chunk_length)
    ]
    if not windows:
        raise ValueError(f"the chunk bench needs episodes of at least {chunk_length} frames")

    def frame(e: int, k: int) -> dict[str, torch.Tensor]:
        return {key: value[k : k + 1] for key, value in episodes[e].items()}

    def run_chunk(e: int, k: int, u_ref: torch.Tensor) -> float:
        chunked_base.chunk = u_ref[None]
        batch = frame(e, k)
        tic = time.perf_counter()
        chunked.predict_action_chunk(batch)
        return time.perf_counter() - tic

    def run_steps(e: int, k: int, u_ref: torch.Tensor) -> float:
        stepped_base.actions = list(u_ref[:, None, :])
        batches = [frame(e, k + t) for t in range(chunk_length)]
        tic = time.perf_counter()
        for batch in batches:
            stepped.select_action(batch)
        return time.perf_counter() - tic

    for policy in (chunked, stepped):  # warm up: trace the one-env graph, first calls
        policy.reset()
    u_warm = low + (high - low) * torch.rand(chunk_length, len(low), generator=generator)
    run_chunk(0, 0, u_warm)
    run_steps(0, 0, u_warm)
    chunk_s, steps_s, changed, fallback = [], [], 0, 0
    with torch.no_grad():
        for i in range(chunks):
            e, k = windows[i % len(windows)]
            if k == 0:
                chunked.reset()
                stepped.reset()
            u_ref = low + (high - low) * torch.rand(chunk_length, len(low), generator=generator)
            if i % 2:
                steps_s.append(run_steps(e, k, u_ref))
                chunk_s.append(run_chunk(e, k, u_ref))
            else:
                chunk_s.append(run_chunk(e, k, u_ref))
                steps_s.append(run_steps(e, k, u_ref))
            diagnostics = chunked.last_chunk_diagnostics
            changed += int(diagnostics.changed[:, 1:].sum())
            fallback += int(diagnostics.fallback[:, 1:].sum())
    chunk_ms, steps_ms = 1000 * np.asarray(chunk_s), 1000 * np.asarray(steps_s)
    imagined = max(chunks * (chunk_length - 1), 1)
    return {
        "chunk_length": chunk_length,
        "chunks": chunks,
        "chunk_ms_p50": float(np.percentile(chunk_ms, 50)),
        "chunk_ms_p10": float(np.percentile(chunk_ms, 10)),
        "single_steps_ms_p50": float(np.percentile(steps_ms, 50)),
        "single_steps_ms_p10": float(np.percentile(steps_ms, 10)),
        "chunk_over_single_steps_p50": float(np.median(chunk_ms / steps_ms)),
        "chunk_over_single_steps_p10": float(np.percentile(chunk_ms, 10) / np.percentile(steps_ms, 10)),
        "imagined_changed_share": changed / imagined,
        "imagined_fallback_share": fallback / imagined,
    }
