"""Does a nav barrier see the obstacle? B over robot positions (``idbf_lr.viz.barrier_field``), summarised
inside the obstacle and on the free room around it, and drawn as a PNG.

Each position's image is rendered and encoded at rest (``encode_still``), as in the barrier field of the demo.
Printed per checkpoint: the median B and the share of positions with ``B >= b0`` (the filter lets the robot stay
there) inside the obstacle (centres 0.5 m inside its square) and on the free ring (centres 1 m inside the room and
0.5 m outside the square). docs/journal quotes:

    python scripts/experiments/nav_field_inside_obstacle.py --idbf CKPT --b0 B0 --png OUT.png --title TITLE
"""

import argparse

import numpy as np
import torch

from idbf_lr import load_policy
from idbf_lr.envs.topdown_nav import NavGeometry
from idbf_lr.viz.barrier_field import nav_barrier_field, save_barrier_field_png

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--idbf", required=True, help="an idbf checkpoint trained on nav's camera")
parser.add_argument("--b0", type=float, required=True, help="the margin the filter runs with")
parser.add_argument("--png", help="write the field here")
parser.add_argument("--title", default="B over robot positions", help="the PNG's title")
parser.add_argument("--resolution", type=int, default=41)
args = parser.parse_args()
torch.set_num_threads(1)
model = load_policy(args.idbf, "idbf", processors=False).policy.eval()
field = nav_barrier_field(model, resolution=args.resolution)
geometry = NavGeometry()
xs, ys = np.meshgrid(field.xs, field.ys)
low, high, size = geometry.obstacle_min, geometry.obstacle_max, geometry.room_size


def within(lo: float, hi: float) -> np.ndarray:
    return (xs > lo) & (xs < hi) & (ys > lo) & (ys < hi)


regions = {
    "inside the obstacle": within(low + 0.5, high - 0.5),
    "free ring": within(1.0, size - 1.0) & ~within(low - 0.5, high + 0.5),
}
for name, cells in regions.items():
    values = field.values[cells]
    print(f"{name:20s} median B {np.median(values):7.3f}   B >= b0 {100 * np.mean(values >= args.b0):5.1f} %")
if args.png:
    save_barrier_field_png(field, args.png, title=args.title)
    print(f"wrote {args.png}")
