"""The networks shared by the project's LeRobot policy plugins, and two tensor helpers of their losses.

Where this sits: trainer -> checkpoint. The image encoders (a strided-conv one and a spatial-softmax
keypoint one), the transposed-conv decoder and plain MLPs here are the parts `latent_world_model`,
`bc_density` and `idbf` build their models from; `scalar_mlp_value_and_gradient` is the filter's fast
dB/dx. Nothing here knows about features, checkpoints, environments, filters or the CLI (the checks on
those are in `idbf_lr.policies.checks`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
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


# --- tensor helpers of the models' losses and logs --------------------------------------------------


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
    "ACTIVATIONS",
    "ENCODER_TYPES",
    "ConvImageDecoder",
    "ConvImageEncoder",
    "SpatialSoftmaxImageEncoder",
    "as_float",
    "encoder_halvings",
    "make_activation",
    "make_image_encoder",
    "masked_mean",
    "mlp",
    "scalar_mlp_value_and_gradient",
]
