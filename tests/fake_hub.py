"""An in-memory stand-in for the Hugging Face hub at the client boundary (HfApi, snapshot_download).

It keeps each pushed repo as a folder under ``store`` and serves downloads from there, honouring
allow/ignore patterns and tags as the hub does, so LeRobotDataset's real push and pull code runs.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

from huggingface_hub.utils import filter_repo_objects


@dataclass
class _Ref:
    name: str


@dataclass
class _RepoUrl:
    repo_id: str


@dataclass
class _Refs:
    branches: list = field(default_factory=list)
    tags: list = field(default_factory=list)


def _validate_card_locally(card, repo_type=None) -> None:
    """The hub validates a card's YAML header over HTTP; here we only check that it parses."""
    import yaml

    header = str(card).split("---")[1]
    yaml.safe_load(header)


class FakeHub:
    def __init__(self, store: Path):
        self.store = Path(store)
        self.tags: dict[str, set[str]] = {}
        self.calls: list[str] = []

    def repo_dir(self, repo_id: str) -> Path:
        return self.store / repo_id

    # --- HfApi surface used by LeRobot -------------------------------------------------------
    def create_repo(self, repo_id, private=False, repo_type=None, exist_ok=False, **_):
        self.calls.append("create_repo")
        self.repo_dir(repo_id).mkdir(parents=True, exist_ok=True)
        self.tags.setdefault(repo_id, set())
        return _RepoUrl(repo_id)

    def create_branch(self, repo_id, branch, **_):  # noqa: D102
        self.calls.append("create_branch")

    def upload_folder(
        self,
        repo_id,
        folder_path,
        repo_type=None,
        revision=None,
        allow_patterns=None,
        ignore_patterns=None,
        **_,
    ):
        self.calls.append("upload_folder")
        folder = Path(folder_path)
        files = [p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()]
        for rel in filter_repo_objects(files, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns):
            target = self.repo_dir(repo_id) / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(folder / rel, target)

    upload_large_folder = upload_folder

    def upload_file(self, path_or_fileobj, path_in_repo, repo_id, **_):
        self.calls.append("upload_file")
        target = self.repo_dir(repo_id) / path_in_repo
        target.parent.mkdir(parents=True, exist_ok=True)
        data = path_or_fileobj if isinstance(path_or_fileobj, bytes) else Path(path_or_fileobj).read_bytes()
        target.write_bytes(data)

    def delete_tag(self, repo_id, tag, **_):
        self.tags.get(repo_id, set()).discard(tag)

    def create_tag(self, repo_id, tag, **_):
        self.tags.setdefault(repo_id, set()).add(tag)

    def list_repo_refs(self, repo_id, repo_type=None, **_):
        if not self.repo_dir(repo_id).exists():
            from huggingface_hub.errors import RepositoryNotFoundError

            raise RepositoryNotFoundError(f"404 Client Error: repository {repo_id} not found")
        return _Refs(branches=[_Ref("main")], tags=[_Ref(t) for t in sorted(self.tags.get(repo_id, ()))])

    def snapshot_download(
        self,
        repo_id,
        repo_type=None,
        revision=None,
        local_dir=None,
        allow_patterns=None,
        ignore_patterns=None,
        **_,
    ):
        self.calls.append("snapshot_download")
        source = self.repo_dir(repo_id)
        if not source.is_dir():
            from huggingface_hub.errors import RepositoryNotFoundError

            raise RepositoryNotFoundError(f"404 Client Error: repository {repo_id} not found")
        if local_dir is None:  # the hub's cache
            local_dir = self.store.parent / "hub_cache" / repo_id
        files = [p.relative_to(source).as_posix() for p in source.rglob("*") if p.is_file()]
        for rel in filter_repo_objects(files, allow_patterns=allow_patterns, ignore_patterns=ignore_patterns):
            target = Path(local_dir) / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source / rel, target)
        return str(local_dir)

    def install(self, monkeypatch) -> FakeHub:
        """Route LeRobot's and huggingface_hub's client calls here for the rest of the test."""
        import huggingface_hub
        import huggingface_hub.hub_mixin
        import huggingface_hub.repocard
        import lerobot.datasets.lerobot_dataset as lerobot_dataset
        import lerobot.datasets.utils as lerobot_utils
        import lerobot.utils.hub as lerobot_hub

        monkeypatch.setattr(lerobot_dataset, "HfApi", lambda *a, **k: self)
        monkeypatch.setattr(lerobot_utils, "HfApi", lambda *a, **k: self)
        monkeypatch.setattr(lerobot_dataset, "snapshot_download", self.snapshot_download)
        monkeypatch.setattr(huggingface_hub.hub_mixin, "HfApi", lambda *a, **k: self)
        monkeypatch.setattr(lerobot_hub, "HfApi", lambda *a, **k: self)  # push_to_hub of policies, configs
        monkeypatch.setattr(huggingface_hub, "snapshot_download", self.snapshot_download)
        monkeypatch.setattr(huggingface_hub, "HfApi", lambda *a, **k: self)  # idbf-lr push-policy
        monkeypatch.setattr(huggingface_hub.repocard, "upload_file", self.upload_file)
        monkeypatch.setattr(huggingface_hub.repocard.RepoCard, "validate", _validate_card_locally)
        return self
