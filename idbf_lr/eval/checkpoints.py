"""Loading a checkpoint for an env: the same ``load_policy``, plus a check that it was trained on that env.

Data flow: checkpoint -> **eval** (rollouts, the gate, the barrier report). A checkpoint records the features
it was trained on (``config.json``); an env has its own (``EnvSpec``). Evaluating a nav barrier on driving
runs without any error in PyTorch and means nothing, so every evaluation loads through here.
"""

from __future__ import annotations

from pathlib import Path

from idbf_lr.envs.spec import get_env_spec
from idbf_lr.policies.loading import LoadedPolicy, load_policy


def env_feature_mismatch(config, env: str) -> str | None:
    """What differs between a policy config's features and ``env``'s (one phrase), or ``None``."""
    spec = get_env_spec(env)
    h, w, c = spec.image_shape
    features = {**(config.input_features or {}), **(config.output_features or {})}
    image_key = getattr(config, "image_key", "observation.image")
    expected = {
        "observation.state": (spec.state_dim,),
        image_key: (c, h, w),
        "action": (spec.action_dim,),
    }
    for key, shape in expected.items():
        feature = features.get(key)
        if feature is not None and tuple(feature.shape) != shape:
            return f"{key} {tuple(feature.shape)} in the checkpoint vs {shape} in env {env}"
    return None


def load_for_env(
    path: str | Path,
    expected_type: str | tuple[str, ...] | None,
    env: str,
    device: str = "cpu",
    processors: bool = True,
) -> LoadedPolicy:
    """``load_policy`` that refuses a checkpoint trained on other features than ``env``'s.

    Raises:
        ValueError: (one line) the checkpoint's state, image or action shape is not the env's.
    """
    loaded = load_policy(path, expected_type, device=device, processors=processors)
    mismatch = env_feature_mismatch(loaded.policy.config, env)
    if mismatch is not None:
        raise ValueError(f"{path} was trained for another env than {env}: {mismatch}")
    return loaded
