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


def road_reference(
    speed: Tensor,
    road: Tensor,
    cruise_speed: float,
    wheelbase: float = 2.5,
    max_steer: float = 0.5,
    throttle_accel: float = 4.0,
    brake_decel: float = 8.0,
    drag: float = 0.01,
    rolling: float = 0.1,
) -> Tensor:
    """(B, 3) (steer, throttle, brake) of road's lane follower at ``cruise_speed`` m/s, from the speed (B,) m/s
    and ``road`` (B, 4) = (lateral offset m, heading error rad, curvature 1/m, curvature ahead 1/m); the
    same law as ``idbf_lr.envs.road.road_reference_action`` (Stanley steering with curvature feed-forward,
    gains 1.0 and 0.5 / (v + 1 m/s); speed gain 1.5 1/s with drag compensation), the car's constants
    ``RoadEnv``'s."""
    d, e, kappa = road[..., 0], road[..., 1], road[..., 2]
    angle = torch.atan(wheelbase * kappa) - e - torch.atan(0.5 * d / (speed.clamp(min=0.0) + 1.0))
    command = 1.5 * (cruise_speed - speed) + drag * speed**2 + rolling
    return torch.stack(
        [
            (angle / max_steer).clamp(-1.0, 1.0),
            (command / throttle_accel).clamp(0.0, 1.0),
            (-command / brake_decel).clamp(0.0, 1.0),
        ],
        dim=-1,
    )


class ReferencePolicy(PreTrainedPolicy):
    """pi_ref of the paper (nav, driving) and of the push and road tasks; ``select_action(batch) -> (B, m)``
    actions in the env's action box."""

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
        if self.config.task in ("nav", "push", "road") and OBS_ENV_STATE not in batch:
            source = {"nav": "TopDownNavEnv", "push": "PushEnv", "road": "RoadEnv"}[self.config.task]
            needed = "the road ahead" if self.config.task == "road" else "the goal"
            raise KeyError(
                f"{self.config.task} reference needs {needed} in {OBS_ENV_STATE!r} ({source} provides it)"
            )
        if self.config.task == "road":
            return road_reference(
                state[..., 0], batch[OBS_ENV_STATE][..., :4].to(state.dtype), self.config.road_speed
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


__all__ = ["ACTION", "ReferencePolicy", "nav_reference", "push_reference", "road_reference"]
