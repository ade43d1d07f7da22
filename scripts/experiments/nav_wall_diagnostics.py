"""Why does the nav filter fail at one wall? B, the world model and the BC density, wall by wall.

For robots at rest near each wall of the room (`encode_still`, as `idbf-lr eval-barrier` encodes them):

1. B along lines through the left/right walls (y = 5, 7.5) and the bottom/top walls (x = 5, 7.5);
2. the world model's latent distances between robots 1 m / 0.5 m / 0.5 m apart walking out of the room,
   and its predicted latent motion over 5 full-speed steps outward from 1 m (is the world model symmetric?);
3. the BC density ratio pi_BC(u | s) / p(u) of the full-speed outward and inward action 0.5 m from each
   wall: the contrastive sampler keeps a candidate as x_unsafe only where it is below
   `density_threshold` (0.3 in the first nav iDBF stage, 0.6 in the shipped one);
4. the BC density pi_BC(u | s) itself, outward / inward at full and half speed, 0.5 m and 4.5 m from
   each wall.

docs/journal/2026-research-log.md ("Nav robustness suite") quotes:

    python scripts/experiments/nav_wall_diagnostics.py --idbf policies/nav/idbf --bc-density policies/nav/bc_density
"""

import argparse

import numpy as np
import torch

from idbf_lr import load_policy
from idbf_lr.envs.spec import images_to_tensor, make_sim_env

parser = argparse.ArgumentParser()
parser.add_argument("--idbf", default="policies/nav/idbf")
parser.add_argument("--bc-density", default="policies/nav/bc_density")
args = parser.parse_args()

idbf = load_policy(args.idbf, "idbf", processors=False).policy
bc, bc_pre, _ = load_policy(args.bc_density, "bc_density")
env = make_sim_env("nav")


@torch.no_grad()
def latents(points: list[list[float]]) -> torch.Tensor:
    return idbf.encode_still(images_to_tensor(np.stack([env.render_state(np.array(p)) for p in points])))


print("1. B of a robot at rest")
offsets = [-0.5, 0.0, 0.3, 0.6, 1.0, 1.5]
for line in (5.0, 7.5):
    for wall, points in (
        ("left", [[o, line] for o in offsets]),
        ("right", [[10.0 - o, line] for o in offsets]),
        ("bottom", [[line, o] for o in offsets]),
        ("top", [[line, 10.0 - o] for o in offsets]),
    ):
        with torch.no_grad():
            values = idbf.barrier(latents(points)).numpy()
        shown = "  ".join(f"{o:+.1f} m in: {v:+.2f}" for o, v in zip(offsets, values, strict=True))
        print(f"   {wall:6s} wall, line at {line}: {shown}")

print("2. world model: latent gaps walking out (1 m, 0.5 m, 0.5 m apart) and 5-step predicted motion")
walls = {"left": (0, -1.0), "right": (0, 1.0), "bottom": (1, -1.0), "top": (1, 1.0)}
for line in (5.0, 7.5):
    for wall, (axis, sign) in walls.items():
        edge = 0.0 if sign < 0 else 10.0
        points = []
        for distance in (2.0, 1.0, 0.5, 0.0):
            point = [line, line]
            point[axis] = edge - sign * distance
            points.append(point)
        z = latents(points)
        gaps = np.linalg.norm(np.diff(z.numpy(), axis=0), axis=1)
        u = torch.zeros(1, 5, 2)
        u[..., axis] = sign
        with torch.no_grad():
            path = idbf.model.predict(z[1:2], u)[0]
        print(
            f"   {wall:6s} at {line}: gaps {np.round(gaps, 2)}, predicted motion {float((path[-1] - path[0]).norm()):.2f}"
        )

print("3. BC density ratio pi(u | s) / p(u) of full-speed outward / inward actions 0.5 m from each wall")
grid = torch.tensor(
    [[x, y] for x in np.linspace(0.2, 9.8, 12) for y in np.linspace(0.2, 9.8, 12)], dtype=torch.float32
)


@torch.no_grad()
def ratio(state: list[float], action: list[float]) -> float:
    u = torch.tensor([[action]], dtype=torch.float32)
    log_p = bc.log_prob(bc_pre({"observation.state": torch.tensor([state])}), u)
    mixture = bc.mixture(bc_pre({"observation.state": grid}))
    per_state = mixture.log_prob(u.reshape(1, -1, 2).expand(mixture.logits.shape[0], -1, -1))
    log_marginal = torch.logsumexp(per_state, dim=0) - np.log(len(grid))
    return float((log_p - log_marginal.reshape(log_p.shape)).exp())


for line in (2.5, 5.0, 7.5):
    for wall, (axis, sign) in walls.items():
        edge = 0.0 if sign < 0 else 10.0
        state = [line, line]
        state[axis] = edge - sign * 0.5
        outward = [0.0, 0.0]
        outward[axis] = sign
        inward = [-v for v in outward]
        print(f"   {wall:6s} wall at {line}: out {ratio(state, outward):.2f}, in {ratio(state, inward):.2f}")


print("4. BC density pi(u | s) of outward / inward actions, full and half speed")


@torch.no_grad()
def density(state: list[float], action: list[float]) -> float:
    u = torch.tensor([[action]], dtype=torch.float32)
    return float(bc.density(bc_pre({"observation.state": torch.tensor([state])}), u))


for distance in (0.5, 4.5):
    for wall, (axis, sign) in walls.items():
        edge = 0.0 if sign < 0 else 10.0
        state = [5.0, 5.0]
        state[axis] = edge - sign * distance
        shown = []
        for speed in (1.0, 0.5):
            outward = [0.0, 0.0]
            outward[axis] = sign * speed
            shown.append(
                f"speed {speed}: out {density(state, outward):.3f} in {density(state, [-v for v in outward]):.3f}"
            )
        print(f"   {wall:6s} wall, {distance} m in (line at 5): " + ", ".join(shown))
