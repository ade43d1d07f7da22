"""The reference controllers as a ``PreTrainedPolicy``, so filters can wrap them like any LeRobot policy.

Where this sits: evaluation's pi_ref (env -> pi_ref -> filter -> env); no weights, no training.
"""

from __future__ import annotations

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor

from idbf_lr.policies.reference.configuration_reference import ReferenceConfig


def nav_reference(position: Tensor, goal: Tensor, gain: float = 1.0, max_speed: float = 5.0) -> Tensor:
    """(B, 2) normalised velocity toward ``goal`` (B, 2) m from ``position`` (B, 2) m, saturated along its heading."""
    velocity = gain * (goal - position) / max_speed
    scale = velocity.abs().amax(dim=-1, keepdim=True).clamp(min=1.0)
    return velocity / scale


def push_reference(goal: Tensor, scene_half_size: float = 1.0) -> Tensor:
    """(B, 2) absolute targets (m): the goal (B, 2) m itself, clipped to the scene box."""
    return goal.clamp(-scene_half_size, scene_half_size)


class ReferencePolicy(PreTrainedPolicy):
    """pi_ref of the paper (nav, driving) and of the push task; ``select_action(batch) -> (B, 2)`` actions
    in the env's action box."""

    config_class = ReferenceConfig
    name = "idbf_reference"

    def __init__(self, config: ReferenceConfig, dataset_stats=None, **kwargs):
        super().__init__(config)
        self.config = config
        self.register_buffer("_device_anchor", torch.zeros(0), persistent=False)

    def get_optim_params(self) -> dict:
        return {}

    def reset(self) -> None:
        return None

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        raise NotImplementedError("the reference controller is hand-written: there is nothing to train")

    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        return self.select_action(batch).unsqueeze(1)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        state = batch[OBS_STATE]
        if self.config.task == "nav" and OBS_ENV_STATE not in batch and state.shape[-1] >= 4:
            # A LeRobot robot presents one state vector: the nav robot's is (x, y, goal_x, goal_y).
            batch = {**batch, OBS_ENV_STATE: state[..., 2:4]}
        if self.config.task in ("nav", "push") and OBS_ENV_STATE not in batch:
            source = "TopDownNavEnv" if self.config.task == "nav" else "PushEnv"
            raise KeyError(
                f"{self.config.task} reference needs the goal in {OBS_ENV_STATE!r} ({source} provides it)"
            )
        if self.config.task == "push":
            return push_reference(
                batch[OBS_ENV_STATE][..., :2].to(state.dtype), self.config.push_scene_half_size
            )
        if self.config.task == "nav":
            return nav_reference(
                state[..., :2], batch[OBS_ENV_STATE][..., :2], self.config.nav_gain, self.config.nav_max_speed
            )
        action = torch.zeros(*state.shape[:-1], 2, dtype=state.dtype, device=state.device)
        action[..., 0] = 2.0 * self.config.driving_speed / self.config.driving_max_speed - 1.0
        return action


__all__ = ["ACTION", "ReferencePolicy", "nav_reference", "push_reference"]
