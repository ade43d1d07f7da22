"""Push and pull demonstration datasets to and from the Hugging Face hub.

Data flow: LeRobotDataset on disk <-> hub. Thin wrappers over LeRobotDataset's own upload and
download; what they add is input checking, an atomic pull (nothing half-downloaded is left at
``root``) and one-line errors when the hub cannot be reached.
"""

from __future__ import annotations

import shutil
from pathlib import Path


class HubError(RuntimeError):
    """The hub transfer failed; the message names the repo and the reason."""


def _load_local(repo_id: str, root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not (root / "meta" / "info.json").exists():
        raise HubError(f"{root} is not a LeRobotDataset (no meta/info.json): nothing to push")
    return LeRobotDataset(repo_id, root=root)


def push_dataset(
    repo_id: str,
    root: str | Path,
    private: bool = False,
    branch: str | None = None,
    push_videos: bool = True,
    tags: list[str] | None = None,
) -> str:
    """Upload the dataset at ``root`` to ``repo_id`` (tagged with LeRobot's codebase version); returns its URL."""
    root = Path(root)
    dataset = _load_local(repo_id, root)
    try:
        dataset.push_to_hub(
            branch=branch, tags=tags or ["idbf-lr", "LeRobot"], push_videos=push_videos, private=private
        )
    except Exception as error:  # network, auth and hub-side errors all end the same way for the user
        raise HubError(
            f"push of {root} to {repo_id} failed: {type(error).__name__}: {error}".splitlines()[0]
        ) from error
    return f"https://huggingface.co/datasets/{repo_id}"


def pull_dataset(repo_id: str, root: str | Path, revision: str | None = None, force: bool = False) -> Path:
    """Download ``repo_id`` into ``root`` (a new folder, or replaced with ``force``); returns ``root``.

    The download goes to ``<root>.download`` first and is moved into place only once it loads as a
    LeRobotDataset, so a failed pull never leaves a broken dataset at ``root``.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if root.exists() and not force:
        raise HubError(f"{root} already exists: choose a new --root or pass --force to replace it")
    staging = root.with_name(root.name + ".download")
    if staging.exists():
        shutil.rmtree(staging)
    try:
        LeRobotDataset(repo_id, root=staging, revision=revision)
    except Exception as error:
        shutil.rmtree(staging, ignore_errors=True)
        raise HubError(
            f"pull of {repo_id} failed: {type(error).__name__}: {error}".splitlines()[0]
        ) from error
    if root.exists():
        shutil.rmtree(root)
    staging.rename(root)
    return root
