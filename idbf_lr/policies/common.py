"""Building blocks shared by the project's LeRobot policy plugins.

Where this sits: trainer -> checkpoint. The networks here (a strided-conv image encoder, its
transposed-conv mirror, plain MLPs) are used by `latent_world_model` and `bc_density`; the
checkpoint checks turn LeRobot's silent or multi-line load failures into one-line ValueErrors that
name the mismatch. Nothing here knows about environments, filters or the CLI.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors import safe_open
from torch import Tensor, nn

ENCODER_TYPES = ("conv", "spatial_softmax")

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "silu": nn.SiLU,
    "tanh": nn.Tanh,
    "gelu": nn.GELU,
}


def make_activation(name: str) -> nn.Module:
    """Return a fresh activation module by name (one of `ACTIVATIONS`)."""
    if name not in ACTIVATIONS:
        raise ValueError(f"Unknown activation '{name}'; choose one of {sorted(ACTIVATIONS)}.")
    return ACTIVATIONS[name]()


def mlp(in_dim: int, hidden_dims: Sequence[int], out_dim: int, activation: str = "relu") -> nn.Sequential:
    """A plain MLP `in_dim -> hidden_dims... -> out_dim` with NO activation after the last layer."""
    dims = [in_dim, *hidden_dims, out_dim]
    layers: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
        layers.append(nn.Linear(d_in, d_out))
        if i < len(dims) - 2:
            layers.append(make_activation(activation))
    return nn.Sequential(*layers)


class ConvImageEncoder(nn.Module):
    """Strided-conv encoder: image (N, C, H, W) in [0, 1] -> feature vector (N, feature_dim).

    Each conv layer has kernel 4, stride 2, padding 1, so it halves H and W; H and W must be divisible
    by `2 ** len(channels)`.
    """

    def __init__(
        self,
        image_shape: tuple[int, int, int],
        channels: Sequence[int],
        feature_dim: int,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        c, h, w = image_shape
        layers: list[nn.Module] = []
        c_in = c
        for c_out in channels:
            layers += [
                nn.Conv2d(c_in, c_out, kernel_size=4, stride=2, padding=1),
                make_activation(activation),
            ]
            c_in = c_out
        self.conv = nn.Sequential(*layers)
        scale = 2 ** len(channels)
        self.out_grid = (channels[-1], h // scale, w // scale)
        flat = channels[-1] * (h // scale) * (w // scale)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(flat, feature_dim), make_activation(activation))

    def forward(self, image: Tensor) -> Tensor:
        """image (N, C, H, W) -> features (N, feature_dim)."""
        return self.head(self.conv(image))


def _activation_derivative(activation: nn.Module, pre: Tensor, post: Tensor) -> Tensor:
    """d act / d pre, elementwise, from the pre-activation `pre` and the activation's output `post`."""
    if isinstance(activation, nn.Tanh):
        return 1.0 - post * post
    if isinstance(activation, nn.ReLU):
        return (pre > 0).to(pre.dtype)
    if isinstance(activation, nn.SiLU):
        sigmoid = torch.sigmoid(pre)
        return sigmoid * (1.0 + pre * (1.0 - sigmoid))
    if isinstance(activation, nn.ELU):
        return torch.where(pre > 0, torch.ones_like(pre), post + activation.alpha)
    if isinstance(activation, nn.GELU) and activation.approximate == "none":
        normal = torch.distributions.Normal(0.0, 1.0)
        return normal.cdf(pre) + pre * torch.exp(normal.log_prob(pre))
    raise TypeError(f"no closed-form derivative for {type(activation).__name__}")


@torch.no_grad()
def scalar_mlp_value_and_gradient(net: nn.Sequential, x: Tensor) -> tuple[Tensor, Tensor]:
    """Value (N,) and input gradient (N, in) of a scalar-output `mlp(...)` at x (N, in), without autograd.

    One forward pass that keeps the activations, then the chain rule by hand: a few small matmuls,
    several times cheaper than `torch.autograd.grad` at the batch sizes of a control loop.
    """
    layers = list(net)
    linears = [layer for layer in layers if isinstance(layer, nn.Linear)]
    if not linears or linears[-1].out_features != 1:
        raise ValueError("scalar_mlp_value_and_gradient needs an MLP ending in a Linear(..., 1)")
    derivatives: list[Tensor] = []  # d act / d pre of each hidden layer (mlp alternates Linear, act)
    h = x
    for layer in layers:
        if isinstance(layer, nn.Linear):
            h = layer(h)
        else:
            post = layer(h)
            derivatives.append(_activation_derivative(layer, h, post))
            h = post
    grad = linears[-1].weight.expand(x.shape[0], -1)  # (N, hidden_last)
    for linear, derivative in zip(reversed(linears[:-1]), reversed(derivatives), strict=True):
        grad = (grad * derivative) @ linear.weight
    return h.squeeze(-1), grad


class SpatialSoftmaxImageEncoder(nn.Module):
    """Keypoint encoder: image (N, C, H, W) in [0, 1] -> feature vector (N, feature_dim).

    A stride-2 conv (kernel 4) halves H and W, further 3x3 convs keep the size, a last 3x3 conv gives
    `num_keypoints` heat maps, and a spatial softmax turns each into its expected image position
    (x, y) in [-1, 1] (Levine et al. 2016; LeRobot's diffusion policy uses the same idea). Good at
    locating small moving objects (the nav robot), which a flatten-and-project encoder finds slowly.
    """

    def __init__(
        self,
        image_shape: tuple[int, int, int],
        channels: Sequence[int],
        feature_dim: int,
        num_keypoints: int = 16,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        c, h, w = image_shape
        layers: list[nn.Module] = [nn.Conv2d(c, channels[0], kernel_size=4, stride=2, padding=1)]
        layers.append(make_activation(activation))
        for c_in, c_out in zip(channels[:-1], channels[1:], strict=True):
            layers += [nn.Conv2d(c_in, c_out, kernel_size=3, padding=1), make_activation(activation)]
        layers.append(nn.Conv2d(channels[-1], num_keypoints, kernel_size=3, padding=1))
        self.conv = nn.Sequential(*layers)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h // 2), torch.linspace(-1, 1, w // 2), indexing="ij")
        self.register_buffer("grid", torch.stack([xs.flatten(), ys.flatten()], dim=-1), persistent=False)
        self.head = nn.Sequential(nn.Linear(2 * num_keypoints, feature_dim), make_activation(activation))

    def keypoints(self, image: Tensor) -> Tensor:
        """image (N, C, H, W) -> expected keypoint positions (N, num_keypoints, 2) in [-1, 1]."""
        attention = self.conv(image).flatten(2).softmax(dim=-1)  # (N, K, H/2 * W/2)
        return attention @ self.grid

    def forward(self, image: Tensor) -> Tensor:
        """image (N, C, H, W) -> features (N, feature_dim)."""
        return self.head(self.keypoints(image).flatten(1))


class ConvImageDecoder(nn.Module):
    """Vector (N, in_dim) -> image (N, C, H, W) in [0, 1] (sigmoid), by stride-2 transposed convs.

    An MLP maps the vector to a (channels[0], H / 2^n, W / 2^n) grid, n = len(channels); transposed
    conv i maps channels[i] -> channels[i + 1] (the last one -> C) and doubles H and W.
    """

    def __init__(
        self,
        in_dim: int,
        image_shape: tuple[int, int, int],
        channels: Sequence[int],
        hidden_dim: int,
        activation: str = "relu",
    ) -> None:
        super().__init__()
        c, h, w = image_shape
        scale = 2 ** len(channels)
        self.grid = (channels[0], h // scale, w // scale)
        self.fc = nn.Sequential(
            nn.Linear(in_dim, hidden_dim),
            make_activation(activation),
            nn.Linear(hidden_dim, channels[0] * self.grid[1] * self.grid[2]),
            make_activation(activation),
        )
        outs = [*channels[1:], c]
        layers: list[nn.Module] = []
        for i, (c_in, c_out) in enumerate(zip(channels, outs, strict=True)):
            layers.append(nn.ConvTranspose2d(c_in, c_out, kernel_size=4, stride=2, padding=1))
            layers.append(nn.Sigmoid() if i == len(outs) - 1 else make_activation(activation))
        self.deconv = nn.Sequential(*layers)

    def forward(self, z: Tensor) -> Tensor:
        """z (N, in_dim) -> image (N, C, H, W) in [0, 1]."""
        return self.deconv(self.fc(z).view(-1, *self.grid))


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


def make_image_encoder(
    encoder_type: str,
    image_shape: tuple[int, int, int],
    channels: Sequence[int],
    feature_dim: int,
    num_keypoints: int,
    activation: str,
) -> nn.Module:
    """The image encoder named by a config's `encoder_type`: "conv" or "spatial_softmax"."""
    if encoder_type == "conv":
        return ConvImageEncoder(image_shape, channels, feature_dim, activation)
    if encoder_type == "spatial_softmax":
        return SpatialSoftmaxImageEncoder(image_shape, channels, feature_dim, num_keypoints, activation)
    raise ValueError(f"Unknown encoder_type '{encoder_type}'; choose one of {ENCODER_TYPES}.")


def encoder_halvings(encoder_type: str, channels: Sequence[int]) -> int:
    """How many times the encoder halves H and W (each must be divisible by 2 to that power)."""
    return 1 if encoder_type == "spatial_softmax" else len(channels)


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


def masked_mean(values: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of `values` over entries where `mask` (broadcastable bool) is True; plain mean if None."""
    if mask is None:
        return values.mean()
    weights = mask.to(values.dtype).expand_as(values)
    return (values * weights).sum() / weights.sum().clamp_min(1.0)


def as_float(t: Tensor) -> float:
    """Detach a scalar tensor to a Python float for LeRobot's logging dict."""
    return float(t.detach().item())


__all__ = [
    "ConvImageDecoder",
    "ConvImageEncoder",
    "SpatialSoftmaxImageEncoder",
    "as_float",
    "check_checkpoint_features",
    "check_checkpoint_type",
    "check_dataset_features",
    "check_state_dict_file",
    "check_checkpoint_exists",
    "looks_like_hub_repo_id",
    "safetensors_shapes",
    "encoder_halvings",
    "make_activation",
    "make_image_encoder",
    "masked_mean",
    "mlp",
    "require_feature",
    "require_image_feature",
]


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
