"""Load any checkpoint folder as a policy plus its saved processors: the one loader of the project.

Where this sits: checkpoint -> filter / evaluation. Evaluation, the filter's builders, the iDBF's BC
density and the scripts all call ``load_policy``; it checks the policy type before LeRobot parses the
config, so a wrong folder fails in one line that names it.

Older checkpoints: a ``config.json`` saved before a config field was removed still holds that field, which
LeRobot's parser refuses. ``read_config`` is the one place that reads a checkpoint's config for this
package (``load_policy`` and each policy's ``from_pretrained`` call it): a removed field
(``REMOVED_FIELDS``) that holds its old default is dropped, any other value is a one-line ValueError.
LeRobot's own parse of a checkpoint (``lerobot-train --policy.path``) does not pass through it.
"""

from __future__ import annotations

import json
import logging
import tempfile
from pathlib import Path
from typing import Any, NamedTuple

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.processor import PolicyProcessorPipeline
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

from idbf_lr.policies.checks import check_checkpoint_exists, check_checkpoint_type, looks_like_hub_repo_id

logger = logging.getLogger(__name__)

_WORLD_MODEL_REMOVED = {"frame_difference": False, "image_error": "mean"}
# Policy type -> removed config field -> the value it holds in a checkpoint that did not use that variant.
REMOVED_FIELDS: dict[str, dict[str, Any]] = {
    "latent_world_model": _WORLD_MODEL_REMOVED,
    "idbf": {
        **_WORLD_MODEL_REMOVED,
        "normalize_barrier_input": False,
        "candidate_sampling": "uniform",
        "candidate_noise_std": 0.5,
        "contrastive_target": "constant",
        "detach_contrastive": True,
        "latent_negatives": 0,
        "latent_negative_scale": 0.5,
        "latent_negative_margin": 0.2,
    },
    "bc_density": {"encoder_type": "conv", "num_keypoints": 16},
}


def drop_removed_fields(raw: dict[str, Any], where: str = "config.json") -> dict[str, Any]:
    """``raw``, a parsed ``config.json``, without the removed fields of its policy type.

    Raises:
        ValueError: a removed field holds another value than its old default (the checkpoint at
            ``where`` used a variant that no longer exists).
    """
    policy_type = raw.get("type")
    removed = REMOVED_FIELDS.get(policy_type, {})
    for name in sorted(removed.keys() & raw.keys()):
        if raw[name] != removed[name]:
            raise ValueError(
                f"{where}: {policy_type} config field `{name}` = {raw[name]!r}: that variant was removed "
                f"(see docs/journal for its results); only the old default {removed[name]!r} still loads."
            )
        logger.debug(
            "%s: dropped the removed %s config field `%s` (its old default)", where, policy_type, name
        )
    return {k: v for k, v in raw.items() if k not in removed}


def read_config(path: str | Path, **kwargs: Any) -> PreTrainedConfig:
    """``PreTrainedConfig.from_pretrained(path, **kwargs)`` of a checkpoint, through ``drop_removed_fields``
    when ``path`` is a local folder (a hub repo id is parsed as it is)."""
    raw = read_local_config(path)
    if raw is None:
        return PreTrainedConfig.from_pretrained(path, **kwargs)
    kept = drop_removed_fields(raw, f"Checkpoint '{path}'")
    if kept == raw:
        return PreTrainedConfig.from_pretrained(path, **kwargs)
    with tempfile.TemporaryDirectory() as folder:
        (Path(folder) / "config.json").write_text(json.dumps(kept, indent=4))
        return PreTrainedConfig.from_pretrained(folder, **kwargs)


def checkpoint_config(
    path: str | Path, policy_type: str, config: PreTrainedConfig | None = None
) -> PreTrainedConfig:
    """The config a ``policy_type`` policy's ``from_pretrained`` builds on: ``config`` if given, else the
    checkpoint's own (``read_config``), after one-line errors for a folder with no ``config.json`` or of
    another policy type."""
    check_checkpoint_exists(path, policy_type)
    check_checkpoint_type(path, policy_type)
    return config if config is not None else read_config(path)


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
    config = read_config(path)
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
