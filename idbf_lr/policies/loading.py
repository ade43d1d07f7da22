"""Load any checkpoint folder as a policy plus its saved processors: the one loader of the project.

Where this sits: checkpoint -> filter / evaluation. Evaluation, the filter's builders, the iDBF's BC
density and the scripts all call ``load_policy``; it checks the policy type before LeRobot parses the
config, so a wrong folder fails in one line that names it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, NamedTuple

from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import PolicyProcessorPipeline
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

from idbf_lr.policies.checks import looks_like_hub_repo_id


class LoadedPolicy(NamedTuple):
    """A policy in eval mode and the processors saved next to it (``None`` where the folder has none)."""

    policy: PreTrainedPolicy
    preprocessor: PolicyProcessorPipeline | None
    postprocessor: PolicyProcessorPipeline | None


def read_local_config(path: str | Path) -> dict[str, Any] | None:
    """The raw ``config.json`` of a local checkpoint folder, or ``None`` if ``path`` is not one."""
    config_file = Path(path) / "config.json"
    if Path(path).is_dir() and config_file.is_file():
        return json.loads(config_file.read_text())
    return None


def checkpoint_type(path: str | Path) -> str:
    """The policy type recorded in a local checkpoint folder; ``FileNotFoundError`` when it has none."""
    raw = read_local_config(path)
    if raw is None:
        raise FileNotFoundError(f"no checkpoint at {path} (config.json missing)")
    return str(raw.get("type"))


def load_policy(
    path: str | Path,
    expected_type: str | tuple[str, ...] | None = None,
    device: str = "cpu",
    processors: bool = True,
) -> LoadedPolicy:
    """Load the checkpoint folder at ``path`` on ``device``, in eval mode, with its saved processors.

    Args:
        path: a ``save_pretrained`` / ``lerobot-train`` ``pretrained_model`` folder.
        expected_type: the policy type(s) the caller accepts (e.g. ``"idbf"``); ``None`` accepts any
            type LeRobot knows (this package's types are registered on import).
        device: where the weights and the preprocessor's device step go.
        processors: also load ``policy_preprocessor.json`` / ``policy_postprocessor.json`` when present.

    Raises:
        FileNotFoundError: no ``config.json`` at ``path``.
        ValueError: the checkpoint holds another policy type than ``expected_type``.
    """
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    import idbf_lr.policies  # noqa: F401  (registers this package's policy types)

    accepted = (expected_type,) if isinstance(expected_type, str) else expected_type
    if read_local_config(path) is None:
        kind = " or ".join(accepted) + " " if accepted else ""
        raise FileNotFoundError(f"no {kind}checkpoint at {path} (config.json missing)")
    found = checkpoint_type(path)
    if accepted is not None and found not in accepted:
        raise ValueError(
            f"Checkpoint '{path}' is a '{found}' policy, not {' or '.join(map(repr, accepted))} "
            "(policy type mismatch)."
        )
    config = PreTrainedConfig.from_pretrained(path)
    config.device = device
    policy = get_policy_class(found).from_pretrained(path, config=config).eval()
    pre = post = None
    if processors:
        folder = Path(path)
        if (folder / f"{POLICY_PREPROCESSOR_DEFAULT_NAME}.json").is_file():
            pre = PolicyProcessorPipeline.from_pretrained(
                path,
                config_filename=f"{POLICY_PREPROCESSOR_DEFAULT_NAME}.json",
                overrides={"device_processor": {"device": device}},
            )
        if (folder / f"{POLICY_POSTPROCESSOR_DEFAULT_NAME}.json").is_file():
            from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

            post = PolicyProcessorPipeline.from_pretrained(
                path,
                config_filename=f"{POLICY_POSTPROCESSOR_DEFAULT_NAME}.json",
                to_transition=policy_action_to_transition,
                to_output=transition_to_policy_action,
            )
    return LoadedPolicy(policy, pre, post)


def resolve_checkpoint(reference: str | Path, relative_to: Path | None = None) -> Path:
    """The local folder of a checkpoint named by ``reference``.

    ``reference`` is a folder (relative to ``relative_to`` when given, else to the working directory) or,
    when no such folder exists, a hub repo id (``owner/name``), downloaded with ``snapshot_download``.

    Raises:
        FileNotFoundError: neither a folder with a ``config.json`` nor a repo id.
    """
    for candidate in ([relative_to / reference] if relative_to is not None else []) + [Path(reference)]:
        if (candidate / "config.json").is_file():
            return candidate
    text = str(reference)
    if looks_like_hub_repo_id(text) and not Path(text).exists():
        import huggingface_hub
        from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError, OfflineModeIsEnabled

        try:
            return Path(huggingface_hub.snapshot_download(repo_id=text))
        except (HfHubHTTPError, LocalEntryNotFoundError, OfflineModeIsEnabled) as error:
            first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
            raise FileNotFoundError(
                f"no checkpoint at {reference}: no such folder, and the hub gave none ({first_line})"
            ) from error
    where = f" (relative to {relative_to})" if relative_to is not None else ""
    raise FileNotFoundError(f"no checkpoint at {reference}{where}: config.json missing and not a hub repo id")
