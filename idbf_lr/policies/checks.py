"""Checks that turn a policy's bad input into one-line errors: features, checkpoint folders, weights.

Where this sits: dataset -> trainer -> checkpoint. A config's `__post_init__`/`validate_features` calls
`require_feature` / `require_image_feature`; `CheckedLoadingMixin.from_pretrained` and the `check_*`
functions turn LeRobot's silent or multi-line load failures (another policy type, features that differ
from the dataset's, weights of another shape, a folder with no `config.json`) into one-line ValueErrors
or FileNotFoundErrors that name the mismatch. Nothing here builds a network or knows about environments,
filters or the CLI.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors import safe_open
from torch import nn

# --- feature validation ---------------------------------------------------------------------------


def require_feature(
    features: dict[str, PolicyFeature] | None,
    key: str,
    ftype: FeatureType,
    where: str,
    ndim: int | None = None,
    shape: tuple[int, ...] | None = None,
) -> PolicyFeature:
    """Return `features[key]`, raising a one-line ValueError if it is missing or of the wrong type/shape."""
    features = features or {}
    if key not in features:
        raise ValueError(f"Missing {where} feature '{key}' (have: {sorted(features)}).")
    ft = features[key]
    if ft.type is not ftype:
        raise ValueError(f"Feature '{key}' must be of type {ftype.name}, got {ft.type.name}.")
    if ndim is not None and len(ft.shape) != ndim:
        raise ValueError(f"Feature '{key}' must have {ndim} dims, got shape {tuple(ft.shape)}.")
    if shape is not None and tuple(ft.shape) != tuple(shape):
        raise ValueError(f"Feature '{key}' must have shape {tuple(shape)}, got {tuple(ft.shape)}.")
    return ft


def require_image_feature(
    features: dict[str, PolicyFeature] | None, key: str, num_halvings: int
) -> tuple[int, int, int]:
    """Validate a (C, H, W) camera feature whose H and W survive `num_halvings` stride-2 convs."""
    ft = require_feature(features, key, FeatureType.VISUAL, "input", ndim=3)
    c, h, w = (int(s) for s in ft.shape)
    scale = 2**num_halvings
    if h % scale or w % scale or c > 4:
        raise ValueError(
            f"Feature '{key}' must be (C<=4, H, W) with H and W divisible by {scale}, got {(c, h, w)}."
        )
    return c, h, w


# --- checkpoint checks ----------------------------------------------------------------------------


def _read_local_config(pretrained_name_or_path: str | Path) -> dict[str, Any] | None:
    """The raw `config.json` of a local checkpoint folder, or None if it is not a local folder."""
    path = Path(pretrained_name_or_path)
    cfg_file = path / "config.json"
    if path.is_dir() and cfg_file.is_file():
        with open(cfg_file) as f:
            return json.load(f)
    return None


def looks_like_hub_repo_id(text: str) -> bool:
    """True for ``owner/name``: one slash, neither absolute nor starting with ``.`` (``./x``, ``../x``)."""
    return not Path(text).is_absolute() and not text.startswith(".") and text.count("/") == 1


def check_checkpoint_exists(pretrained_name_or_path: str | Path, policy_type: str) -> None:
    """Raise a one-line FileNotFoundError for a local path with no ``config.json``.

    A name of the form ``owner/name`` that is not a local folder is left to the hub.
    """
    text = str(pretrained_name_or_path)
    if not looks_like_hub_repo_id(text) and not (Path(text) / "config.json").is_file():
        raise FileNotFoundError(f"no {policy_type} checkpoint at {text} (config.json missing)")


def check_checkpoint_type(pretrained_name_or_path: str | Path, expected_type: str) -> None:
    """Raise a one-line ValueError if a local checkpoint holds another policy type."""
    raw = _read_local_config(pretrained_name_or_path)
    if raw is not None and raw.get("type") != expected_type:
        raise ValueError(
            f"Checkpoint '{pretrained_name_or_path}' is a '{raw.get('type')}' policy, "
            f"not '{expected_type}' (policy type mismatch)."
        )


def check_checkpoint_features(
    pretrained_name_or_path: str | Path, config_features: dict[str, PolicyFeature], keys: Iterable[str]
) -> None:
    """Raise a one-line ValueError if the checkpoint's features `keys` differ from `config_features`.

    `config_features` are the features the caller wants to use (for `make_policy`: those parsed from the
    dataset). Only the features the model consumes (`keys`) are compared.
    """
    raw = _read_local_config(pretrained_name_or_path)
    if raw is None:
        return
    saved = {**(raw.get("input_features") or {}), **(raw.get("output_features") or {})}
    problems = []
    for key in keys:
        if key not in saved:
            continue  # older checkpoints or a feature the checkpoint never declared: weights decide
        saved_shape = tuple(saved[key]["shape"])
        if key not in config_features:
            problems.append(f"'{key}' {saved_shape} is missing")
        elif tuple(config_features[key].shape) != saved_shape:
            problems.append(
                f"'{key}' is {saved_shape} in the checkpoint but {tuple(config_features[key].shape)} here"
            )
    if problems:
        raise ValueError(
            f"Checkpoint '{pretrained_name_or_path}' does not match the dataset features: {'; '.join(problems)}."
        )


def check_dataset_features(
    config_features: dict[str, PolicyFeature], dataset_meta: Any, keys: Iterable[str], policy_type: str
) -> None:
    """Raise a one-line ValueError if the dataset lacks, or reshapes, a feature the policy consumes.

    `dataset_meta` is a `LeRobotDatasetMetadata` (what `make_policy` passes as `dataset_meta`). This
    catches a checkpoint trained on one env being trained further or evaluated on another.
    """
    from lerobot.datasets.utils import dataset_to_policy_features

    available = dataset_to_policy_features(dataset_meta.features)
    problems = []
    for key in keys:
        if key not in config_features:
            continue
        want = tuple(config_features[key].shape)
        if key not in available:
            problems.append(f"the dataset has no '{key}'")
        elif tuple(available[key].shape) != want:
            problems.append(
                f"'{key}' is {tuple(available[key].shape)} in the dataset but {want} in the policy"
            )
    if problems:
        repo = getattr(dataset_meta, "repo_id", "?")
        raise ValueError(f"The {policy_type} policy does not fit dataset '{repo}': {'; '.join(problems)}.")


def safetensors_shapes(model_file: str | os.PathLike[str]) -> dict[str, tuple[int, ...]]:
    """Tensor name -> shape of a safetensors file; a one-line ValueError if it cannot be read."""
    try:
        with safe_open(str(model_file), framework="pt") as f:
            return {k: tuple(f.get_slice(k).get_shape()) for k in f.keys()}  # noqa: SIM118 (safe_open API)
    except Exception as error:  # safetensors raises its own SafetensorError (truncated or not safetensors)
        raise ValueError(f"'{model_file}' is not a readable safetensors file ({error})") from error


def check_state_dict_file(model: nn.Module, model_file: str | os.PathLike[str]) -> None:
    """Raise a one-line ValueError if a safetensors file's tensors do not fit `model` exactly."""
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    found = safetensors_shapes(model_file)
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    wrong = [k for k in sorted(set(expected) & set(found)) if expected[k] != found[k]]
    if missing or unexpected or wrong:
        parts = []
        if wrong:
            k = wrong[0]
            parts.append(
                f"{len(wrong)} tensors differ in shape (e.g. '{k}': {found[k]} in file vs {expected[k]})"
            )
        if missing:
            parts.append(f"{len(missing)} missing (e.g. '{missing[0]}')")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected (e.g. '{unexpected[0]}')")
        raise ValueError(
            f"Weights in '{model_file}' do not match this {type(model).__name__}: {', '.join(parts)}."
        )


class CheckedLoadingMixin:
    """`from_pretrained` with one-line errors for another policy type, mismatched features or weights.

    Put it before `PreTrainedPolicy` in the bases of a policy that declares `config_class` and `name`.
    """

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: Any = None, **kwargs: Any):
        check_checkpoint_exists(pretrained_name_or_path, cls.name)
        check_checkpoint_type(pretrained_name_or_path, cls.name)
        if config is not None and isinstance(config, cls.config_class):
            features = {**(config.input_features or {}), **(config.output_features or {})}
            check_checkpoint_features(pretrained_name_or_path, features, config.used_feature_keys)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model, model_file: str, map_location: str, strict: bool):
        check_state_dict_file(model, model_file)
        return super()._load_as_safetensor(model, model_file, map_location, strict)


TRUST_REPORT_FILE = "trust_report.json"  # written by ``idbf_lr.eval.trust.TrustReport.save``


def saved_trust_report(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The ``trust_report.json`` a checkpoint folder holds (``idbf-lr check --save``, ``idbf-lr train``), or
    ``None``."""
    path = Path(folder) / TRUST_REPORT_FILE
    return json.loads(path.read_text()) if path.is_file() else None


__all__ = [
    "CheckedLoadingMixin",
    "check_checkpoint_exists",
    "check_checkpoint_features",
    "check_checkpoint_type",
    "check_dataset_features",
    "check_state_dict_file",
    "looks_like_hub_repo_id",
    "require_feature",
    "require_image_feature",
    "safetensors_shapes",
    "saved_trust_report",
    "TRUST_REPORT_FILE",
]
