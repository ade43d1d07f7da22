"""Filter variants named on the command line, e.g. ``b0=0.05,alpha=20``, ``b0=0.16,memory_frames=0,ood=off`` or
``fallback=ascent`` or ``fallback=data,fallback_neighbours=10``:
keyword arguments of ``idbf_lr.eval.evaluate.env_filter_config``."""

from __future__ import annotations

FLOAT_KEYS = ("b0", "alpha", "barrier_floor", "disturbance_gain")
INT_KEYS = ("memory_frames", "settle_steps", "fallback_neighbours")


def parse_variant(text: str) -> dict:
    """``"b0=0.1,ood=off"`` -> ``{"b0": 0.1, "ood": False}``; a one-line error for an unknown key."""
    options: dict = {}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        if key in FLOAT_KEYS:
            options[key] = float(value)
        elif key in INT_KEYS:
            options[key] = int(value)
        elif key == "ood":
            options[key] = value == "on"
        elif key == "fallback":
            options[key] = value  # a FallbackConfig mode: zero, ascent, reference_clipped, data
        else:
            raise SystemExit(
                f"unknown variant key {key!r}: choose from {FLOAT_KEYS + INT_KEYS + ('ood', 'fallback')}"
            )
    return options


def add_units_arguments(parser) -> None:
    """``--pixel-units`` and ``--keep-state``: the barrier's data recorded in other units or with fewer state
    entries than the simulator's (``data_units`` reads them)."""
    parser.add_argument("--pixel-units", action="store_true", help="the barrier's data is push in pixels")
    parser.add_argument(
        "--keep-state",
        nargs="*",
        default=None,
        metavar="NAME",
        help="the barrier's data keeps only these entries of the env's observation.state (none named: no state)",
    )


def data_units(args, env: str, idbf_path: str):
    """The ``UnitsMap`` of ``add_units_arguments``' flags (``None``: the simulator's own units and state)."""
    from sim_reference_validation import PIXELS

    from idbf_lr.eval.sim_references import kept_state_units
    from idbf_lr.policies.loading import load_policy

    if args.pixel_units and args.keep_state is not None:
        raise SystemExit("--pixel-units and --keep-state are two datasets: choose one")
    if args.keep_state is not None:
        return kept_state_units(env, args.keep_state, load_policy(idbf_path, "idbf", processors=False).policy)
    return PIXELS if args.pixel_units else None
