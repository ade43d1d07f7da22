"""Filter variants named on the command line, e.g. ``b0=0.05,alpha=20``, ``b0=0.16,memory_frames=0,ood=off`` or
``fallback=ascent``:
keyword arguments of ``idbf_lr.eval.evaluate.env_filter_config``."""

from __future__ import annotations

FLOAT_KEYS = ("b0", "alpha", "barrier_floor")
INT_KEYS = ("memory_frames", "settle_steps")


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
            options[key] = value  # a FallbackConfig mode: zero, ascent, reference_clipped
        else:
            raise SystemExit(
                f"unknown variant key {key!r}: choose from {FLOAT_KEYS + INT_KEYS + ('ood', 'fallback')}"
            )
    return options
