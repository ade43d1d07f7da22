"""Where the policies that ship with the project live: ``policies/<env>/<kind>``.

In a checkout, ``idbf_lr/shipped_policies`` is a link to the repository's ``policies/``; in a wheel the same
folder holds a copy (package data, ``pyproject.toml``), so a non-editable install runs the demo too.
"""

from __future__ import annotations

from pathlib import Path

SHIPPED_POLICIES = (Path(__file__).resolve().parents[1] / "shipped_policies").resolve()


def shipped_checkpoint(env: str, kind: str) -> Path:
    """``policies/<env>/<kind>`` (kind: idbf, bc_density or filtered_reference), with a clear error if it is
    missing."""
    path = SHIPPED_POLICIES / env / kind
    if not (path / "config.json").exists():
        raise FileNotFoundError(f"no shipped {kind} checkpoint for {env!r} at {path} (config.json missing)")
    return path
