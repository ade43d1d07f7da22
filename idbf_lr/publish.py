"""``idbf-lr push-policy``: put a saved policy (ours, a filtered one, or any LeRobot policy) on the hub.

Data flow: checkpoint folder -> **hub**. The policy is loaded and saved again into a staging folder, so what
is uploaded is exactly what ``from_pretrained`` reads back (a filtered policy that links its iDBF, as the
shipped ones do, gets a copy under ``barrier/``), plus the folder's model card.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path


def push_policy(
    path: str | Path,
    repo_id: str,
    *,
    private: bool = False,
    branch: str | None = None,
    commit_message: str | None = None,
) -> str:
    """Upload the checkpoint at ``path`` to the hub model repo ``repo_id``; returns its URL.

    Raises:
        FileNotFoundError: no checkpoint at ``path``.
        RuntimeError: (one line) the hub refused or could not be reached.
    """
    import huggingface_hub

    import idbf_lr.filters.configuration_safety_filtered  # noqa: F401  (registers safety_filtered)
    from idbf_lr.policies.loading import load_policy

    loaded = load_policy(path)
    with tempfile.TemporaryDirectory() as staging:
        folder = Path(staging) / "policy"
        loaded.policy.save_pretrained(folder)
        for processor in (loaded.preprocessor, loaded.postprocessor):
            if processor is not None and not (folder / f"{processor.name}.json").exists():
                processor.save_pretrained(folder)
        card = Path(path) / "README.md"
        if card.is_file():
            shutil.copy2(card, folder / "README.md")
        try:
            api = huggingface_hub.HfApi()
            api.create_repo(repo_id=repo_id, private=private, exist_ok=True)
            if branch is not None:
                api.create_branch(repo_id=repo_id, branch=branch, exist_ok=True)
            api.upload_folder(
                repo_id=repo_id,
                repo_type="model",
                folder_path=folder,
                revision=branch,
                commit_message=commit_message or f"Upload {loaded.policy.config.type} policy (idbf-lr)",
            )
        except Exception as error:  # network, auth and hub-side errors all end the same way for the user
            raise RuntimeError(
                f"push of {path} to {repo_id} failed: {type(error).__name__}: {error}".splitlines()[0]
            ) from error
    return f"https://huggingface.co/{repo_id}"
