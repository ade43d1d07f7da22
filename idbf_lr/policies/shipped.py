"""Where the policies that ship with the repository live: ``policies/<env>/<kind>`` at its root."""

from __future__ import annotations

from pathlib import Path

SHIPPED_POLICIES = Path(__file__).resolve().parents[2] / "policies"


def shipped_checkpoint(env: str, kind: str) -> Path:
    """``policies/<env>/<kind>`` (kind: idbf or bc_density), with a clear error if it is missing."""
    path = SHIPPED_POLICIES / env / kind
    if not (path / "config.json").exists():
        raise FileNotFoundError(f"no shipped {kind} checkpoint for {env!r} at {path} (config.json missing)")
    return path
