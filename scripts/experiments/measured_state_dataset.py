"""Re-record a LeRobotDataset keeping only the state entries a real robot would measure.

The simulators record their true pose as ``observation.state`` (nav's ``x, y``; driving's ``x, y, heading,
speed``), which a user's robot does not report. Each frame of the source goes through
``LeRobotDataset.create`` + ``add_frame`` with ``observation.state`` cut to the named entries (``--keep``), or
left out when none is named; camera, action and timing stay as they are.

python scripts/experiments/measured_state_dataset.py --source data/idbf_driving --target data/idbf_driving_speed \
    --keep speed
python scripts/experiments/measured_state_dataset.py --source data/idbf_nav --target data/idbf_nav_camera
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from units_dataset import rerecord

IMAGE_KEY = "observation.image"
STATE_KEY = "observation.state"


def state_indices(features: dict, keep: list[str]) -> list[int]:
    """Indices of the entries ``keep`` in the source's ``observation.state`` names.

    Raises:
        ValueError: (one line) a name the source's state does not have.
    """
    if not keep:
        return []
    if STATE_KEY not in features:
        raise ValueError(f"the source has no {STATE_KEY} to keep {keep} from")
    names = list(features[STATE_KEY]["names"])
    missing = [name for name in keep if name not in names]
    if missing:
        raise ValueError(f"{STATE_KEY} has no entries {missing}: it has {names}")
    return [names.index(name) for name in keep]


def convert(source: Path, target: Path, repo_id: str, keep: list[str]) -> None:
    """Write ``target``: every episode of ``source`` with ``observation.state`` cut to ``keep``."""
    meta = LeRobotDataset(f"local/{source.name}", root=source).meta
    indices = state_indices(meta.features, keep)
    features = {k: v for k, v in meta.features.items() if k in (IMAGE_KEY, "action")}
    if indices:
        features[STATE_KEY] = {**meta.features[STATE_KEY], "shape": (len(indices),), "names": list(keep)}

    def measured(frame: dict) -> dict:
        values = {"action": frame["action"].numpy().astype(np.float32)}
        if indices:
            values[STATE_KEY] = frame[STATE_KEY].numpy().reshape(-1)[indices].astype(np.float32)
        return values

    rerecord(source, target, repo_id, features, measured)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, required=True)
    parser.add_argument("--target", type=Path, required=True)
    parser.add_argument(
        "--keep", nargs="*", default=[], help="names of the state entries to keep (none: drop it)"
    )
    parser.add_argument("--repo-id", default=None)
    args = parser.parse_args()
    convert(args.source, args.target, args.repo_id or f"local/{args.target.name}", args.keep)


if __name__ == "__main__":
    main()
