"""B of a car driving parallel to the corridor at a fixed lateral offset: does B see the side walls?

Starts the car 2 m along the first straight at ``offset`` metres left (+) or right (-) of the centre-line
(the demonstrations keep within +-1.2 m), heading along the corridor (or ``--heading-error`` rad towards
the nearer wall), at 3.5 m/s; drives pi_ref's straight-ahead action for 40 steps and prints B every 6
frames, encoded as the filter does (docs/journal/2026-research-log.md, "A tracker with finite memory"):

    python scripts/experiments/driving_barrier_vs_offset.py --idbf <idbf> --memory-frames 40
"""

import argparse

import numpy as np
import torch

from idbf_lr.envs.ego_driving import EgoDrivingEnv
from idbf_lr.envs.spec import images_to_tensor
from idbf_lr.filters.latent import track_sequence
from idbf_lr.policies.loading import load_policy

parser = argparse.ArgumentParser()
parser.add_argument("--idbf", required=True)
parser.add_argument("--memory-frames", type=int, default=40)
parser.add_argument("--heading-error", type=float, nargs="+", default=[0.0, 0.05])
parser.add_argument(
    "--offsets", type=float, nargs="+", default=[-1.8, -1.6, -1.4, -1.2, -0.8, 0.0, 0.8, 1.2, 1.4, 1.6, 1.8]
)
args = parser.parse_args()

policy = load_policy(args.idbf, ("idbf",), processors=False).policy.eval()
env = EgoDrivingEnv()
geometry = env.geometry
action = np.array([0.4, 0.0])  # pi_ref: 3.5 m/s, straight on
for offset in args.offsets:
    for heading_error in args.heading_error:
        point, tangent = geometry.centre_line(np.array(2.0))
        start = point + offset * np.array([-tangent[1], tangent[0]])
        heading = np.arctan2(tangent[1], tangent[0]) + heading_error * np.sign(offset or 1.0)
        env.reset(options={"state": [start[0], start[1], heading, 3.5]})
        frames, states = [env.render()], [env.state.copy()]
        for _ in range(40):
            env.advance(action)
            frames.append(env.render())
            states.append(env.state.copy())
        actions = torch.tensor(action, dtype=torch.float32).expand(len(frames), 2).clone()
        states_t = torch.from_numpy(np.stack(states)).float()
        with torch.no_grad():
            x = track_sequence(
                policy, images_to_tensor(np.stack(frames)), actions, states_t, args.memory_frames
            )
            b = policy.barrier(x).numpy()
        print(
            f"offset {offset:+.1f} m, heading error {heading_error:.2f} rad, wall distance at the end "
            f"{env.wall_distance():.2f} m: B at frames 10..40: " + " ".join(f"{v:.2f}" for v in b[10::6])
        )
