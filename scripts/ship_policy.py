"""Copy a trained checkpoint into policies/<env>/<kind>/ with a model card (data, command, commit, metrics).

Usage: python scripts/ship_policy.py CHECKPOINT_DIR ENV KIND --command "..." --data "..." [--metrics FILE.json]
       [--filter-margin B0] [--filter-memory-frames N] [--filter-settle-steps N]
       (idbf only: the run-time margin, tracker memory and settle steps the filter uses with this checkpoint)
Keeps only what from_pretrained needs (config.json, model.safetensors, the processor files) and refuses
anything over 20 MB, so shipped policies stay small enough for git.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from pathlib import Path

from idbf_lr.policies.cards import card_data, write_card

KEEP = (
    "config.json",
    "model.safetensors",
    "policy_preprocessor.json",
    "policy_postprocessor.json",
    "trust_report.json",  # idbf-lr check --save: wrap reads it
)
MAX_BYTES = 20 * 1024 * 1024


def ship(
    checkpoint: Path,
    env: str,
    kind: str,
    command: str,
    data: str,
    metrics: dict | None,
    filter_margin: float | None = None,
    policies_root: Path | None = None,
    filter_memory_frames: int | None = None,
    filter_settle_steps: int | None = None,
) -> Path:
    """Copy ``checkpoint`` to ``<policies_root>/<env>/<kind>`` (default: this repository's policies/).

    ``filter_*``: the run-time settings recorded in an idbf checkpoint's config (``None``: keep its own)."""
    root = policies_root if policies_root is not None else Path(__file__).resolve().parents[1] / "policies"
    target = root / env / kind
    source_type = json.loads((checkpoint / "config.json").read_text()).get("type")
    settings = {
        "filter_margin": filter_margin,
        "filter_memory_frames": filter_memory_frames,
        "filter_settle_steps": filter_settle_steps,
    }
    settings = {key: value for key, value in settings.items() if value is not None}
    if settings and source_type != "idbf":
        raise SystemExit(
            f"--{'/--'.join(k.replace('_', '-') for k in settings)} applies to idbf checkpoints only, "
            f"{checkpoint} is '{source_type}'"
        )
    if target.exists():
        shutil.rmtree(target)
    target.mkdir(parents=True)
    for path in checkpoint.iterdir():
        if path.name in KEEP or (path.name.startswith("policy_") and path.suffix == ".safetensors"):
            shutil.copy2(path, target / path.name)
    config = json.loads((target / "config.json").read_text())
    for key in ("bc_density_path", "world_model_path", "pretrained_path"):  # machine-local paths do not ship
        if config.get(key):
            config[key] = None
    config.update(settings)
    (target / "config.json").write_text(json.dumps(config, indent=4))
    size = sum(p.stat().st_size for p in target.iterdir())
    if size > MAX_BYTES:
        raise SystemExit(f"{target} is {size / 1e6:.1f} MB, over the 20 MB limit for shipped policies")
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    card = [
        f"# idbf-lr {kind} for `{env}`",
        "",
        f"A `{config.get('type')}` LeRobot policy plugin of idbf-lr (load with `from_pretrained` on this folder).",
        "",
        f"- **Data:** {data}",
        f"- **Training command:** `{command}`",
        f"- **Code commit:** {commit} (training ran on the commit before this card was written)",
        f"- **Size:** {size / 1e6:.2f} MB",
        *(
            [f"- **Run-time margin b0 (`filter_margin`):** {filter_margin}"]
            if filter_margin is not None
            else []
        ),
        *(
            [f"- **Filter's latent memory (`filter_memory_frames`):** {filter_memory_frames} frames"]
            if filter_memory_frames
            else []
        ),
        *(
            [f"- **Settle steps after a reset (`filter_settle_steps`):** {filter_settle_steps}"]
            if filter_settle_steps
            else []
        ),
        "",
        "## Metrics",
        "",
        "```json",
        json.dumps(metrics or {}, indent=2),
        "```",
        "",
        "See docs/RESULTS.md for how these were measured and what they mean.",
    ]
    write_card(target, card_data(kind, env, [f"local/idbf_{env}"]), "\n".join(card))
    return target


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("env")
    parser.add_argument("kind")
    parser.add_argument("--command", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--metrics", type=Path)
    parser.add_argument("--filter-margin", type=float)
    parser.add_argument("--filter-memory-frames", type=int)
    parser.add_argument("--filter-settle-steps", type=int)
    args = parser.parse_args()
    metrics = json.loads(args.metrics.read_text()) if args.metrics else None
    print(
        ship(
            args.checkpoint,
            args.env,
            args.kind,
            args.command,
            args.data,
            metrics,
            args.filter_margin,
            filter_memory_frames=args.filter_memory_frames,
            filter_settle_steps=args.filter_settle_steps,
        )
    )
