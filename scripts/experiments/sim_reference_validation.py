"""The imagined loop's references in the simulator, at several margins: the judge of the validation table.

python scripts/experiments/sim_reference_validation.py --env nav --variants b0=0.1 b0=0.05 b0=0

``--pixel-units``: the barrier was trained on push re-recorded in pixels (``units_dataset.py``);
``--keep-state NAME ...``: on data that keeps only those state entries (``measured_state_dataset.py``).
"""

from __future__ import annotations

import argparse
import json
import time

from filter_variants import add_units_arguments, data_units, parse_variant
from units_dataset import PIXEL_OFFSET, PIXEL_SCALE

from idbf_lr.eval.sim_references import SimReferenceConfig, UnitsMap, sim_reference_exits

PIXELS = UnitsMap(
    *(tuple(float(v) for v in a) for a in (PIXEL_OFFSET, PIXEL_SCALE, PIXEL_OFFSET, PIXEL_SCALE))
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", required=True)
    parser.add_argument("--idbf", default=None)
    parser.add_argument("--variants", nargs="+", required=True, help="e.g. b0=0.1 b0=0.05,alpha=20")
    parser.add_argument("--starts", type=int, default=32)
    parser.add_argument("--lookaheads", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    add_units_arguments(parser)
    args = parser.parse_args()
    units = data_units(args, args.env, args.idbf or f"policies/{args.env}/idbf")
    for variant in args.variants:
        tic = time.time()
        config = SimReferenceConfig(
            env=args.env,
            idbf_path=args.idbf or f"policies/{args.env}/idbf",
            filter_options=parse_variant(variant),
            starts=args.starts,
            lookaheads=args.lookaheads,
            seed=args.seed,
            units=units,
        )
        figures = sim_reference_exits(config)
        figures["references"] = {
            name: [round(v["exit_rate_unfiltered"], 3), round(v["exit_rate_filtered"], 3)]
            for name, v in figures["references"].items()
        }
        print(
            json.dumps(
                {"env": args.env, "variant": variant, "seconds": round(time.time() - tic, 1), **figures}
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
