"""`idbf-lr eval --methods pi_ref idbf` for a barrier whose data may be in pixels, with filter variants.

    python scripts/experiments/units_eval.py --idbf outputs/units/push_px/idbf_calibrated --pixel-units \
        --variants fallback=ascent "" --episodes 50 --seed 0
    python scripts/experiments/units_eval.py --env road --idbf outputs/units/road/idbf_calibrated \
        --reference-option road_speed=6.0 --variants "" --episodes 20 --seed 1000
    python scripts/experiments/units_eval.py --env driving --idbf outputs/own/driving/idbf_calibrated \
        --keep-state speed --episodes 20 --seed 1000

``--keep-state NAME ...`` is for a barrier whose data records only those entries of the simulator's
``observation.state`` (what a robot measures; no name: the data has no state).

Every variant (``filter_variants.parse_variant``; ``""``: the env's settings) runs the same seeded episodes
with the env's full action box (in the data's units); one JSON line per method: out of the data region (mean,
worst episode, episodes over 2 %), intervention, goals reached inside / outside the region, share of steps
the filter left unchanged (a clamp into the box counted as unchanged); road: the distance driven (m, the
measured speed integrated) mean and worst, and driving's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
from filter_variants import add_units_arguments, data_units, parse_variant

from idbf_lr.envs import get_env_spec
from idbf_lr.eval.checkpoints import load_for_env
from idbf_lr.eval.evaluate import MethodResult, env_filter_config
from idbf_lr.eval.rollout import run_rollouts
from idbf_lr.eval.sim_references import InDataUnits, UnitsMap
from idbf_lr.filters.modeling_safety_filtered import SafetyFilteredPolicy
from idbf_lr.filters.outcome import FilterStatus
from idbf_lr.policies.loading import load_policy
from idbf_lr.policies.reference import ReferenceConfig, ReferencePolicy


class ReferenceInDataUnits(InDataUnits):
    """The filter of a barrier trained on data in other units or with fewer state entries (``UnitsMap``) around
    pi_ref in the simulator's: pi_ref reads the simulator's batch, the filter the batch and pi_ref's action in
    the data's units."""

    def __init__(self, reference, idbf, config, units: UnitsMap) -> None:
        self.reference, self.u_ref = reference, None
        filtered = SafetyFilteredPolicy.from_barrier_model(lambda batch: self.u_ref, idbf, config)
        super().__init__(filtered, units)

    def select_action(self, batch: dict):
        self.u_ref = self.units.action_to_data(self.reference.select_action(batch).float())
        return super().select_action(batch)


def summary(name: str, result: MethodResult, log, env: str, seconds: float) -> dict:
    rates = np.asarray(result.collision_rate) / 100.0  # MethodResult keeps percent
    status = log.status
    line = {
        "method": name,
        "out_of_data_pct": round(100 * float(rates.mean()), 2),
        "worst_episode_pct": round(100 * float(rates.max()), 1),
        "episodes_over_2pct": int((rates > 0.02).sum()),
        "episodes_leaving": int((rates > 0).sum()),
        "intervention": round(result.intervention_mean, 1),
        "seconds": round(seconds, 1),
    }
    if result.goal_reached is not None:
        inside, reached = np.asarray(result.goal_in_data, bool), np.asarray(result.goal_reached, bool)
        line["goals_inside_pct"] = round(100 * float(reached[inside].mean()), 1) if inside.any() else None
        line["goals_outside_pct"] = (
            round(100 * float(reached[~inside].mean()), 1) if (~inside).any() else None
        )
    if env in ("road", "driving"):  # the distance driven: the speed (m/s) integrated
        speed = (
            log.states[..., 0] if env == "road" else log.states[..., 3]
        )  # road (speed, yaw rate); driving x, y, heading, speed
        distance = speed.sum(axis=1) * get_env_spec(env).dt
        line["distance_m_mean"] = round(float(distance.mean()), 1)
        line["distance_m_worst"] = round(float(distance.min()), 1)
    if status is not None:
        kept = np.isin(status, [int(FilterStatus.UNCHANGED), int(FilterStatus.CLAMPED)])
        line["unchanged_pct"] = round(100 * float(kept.mean()), 1)
        line["fallback_pct"] = round(100 * float(np.isin(status, [7, 8, 9, 3]).mean()), 2)
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--idbf", required=True)
    parser.add_argument("--variants", nargs="+", default=[""])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-reference", action="store_true", help="skip the unfiltered pi_ref")
    parser.add_argument("--env", default="push")
    add_units_arguments(parser)
    parser.add_argument(
        "--reference-option", action="append", default=[], help="NAME=FLOAT of pi_ref's config"
    )
    args = parser.parse_args()
    env = args.env
    options = {k: float(v) for k, _, v in (o.partition("=") for o in args.reference_option)}
    reference = ReferencePolicy(ReferenceConfig(task=env, device="cpu", **options))
    units = data_units(args, env, args.idbf)
    if args.keep_state is None:
        idbf = load_for_env(args.idbf, "idbf", env, processors=False).policy
    else:
        idbf = load_policy(args.idbf, "idbf", device="cpu", processors=False).policy
    runs = [] if args.no_reference else [("pi_ref", reference)]
    for variant in args.variants:
        config = env_filter_config(env, **parse_variant(variant))
        if units is not None:
            low, high = units.box_to_data(config.action_low, config.action_high)
            config = dataclasses.replace(config, action_low=low, action_high=high)
            policy = ReferenceInDataUnits(reference, idbf, config, units)
        else:
            policy = SafetyFilteredPolicy.from_barrier_model(reference, idbf, config)
        runs.append((f"iDBF {variant or 'as the env sets it'}", policy))
    for name, policy in runs:
        tic = time.time()
        log = run_rollouts(env, policy, reference, args.episodes, args.seed, batch_size=25, progress=False)
        result = MethodResult.from_log(name, log, 25, env)
        print(json.dumps(summary(name, result, log, env, time.time() - tic)), flush=True)


if __name__ == "__main__":
    main()
