"""Memory of training from the frame store: RSS before and after opening it, and while reading every frame.

Iterates a whole dataset as 9-frame idbf sequences (batch 32, no workers) through `FrameCachedDataset` and
prints the process's RSS. docs/BENCHMARKS.md quotes:

    python scripts/experiments/frame_store_rss.py --root data/idbf_nav --repo-id local/idbf_nav
"""

import argparse

import psutil
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from idbf_lr.data.frame_cache import FrameCachedDataset

parser = argparse.ArgumentParser()
parser.add_argument("--root", required=True)
parser.add_argument("--repo-id", required=True)
parser.add_argument("--cache-dir", help="frame store folder (default: the user cache dir)")
args = parser.parse_args()

process = psutil.Process()
before = process.memory_info().rss
fps = LeRobotDataset(args.repo_id, root=args.root).fps
deltas = [i / fps for i in range(9)]
keys = ("observation.image", "observation.state", "action")
dataset = LeRobotDataset(args.repo_id, root=args.root, delta_timestamps=dict.fromkeys(keys, deltas))
cached = FrameCachedDataset(dataset, cache_dir=args.cache_dir, keys=keys)
opened = process.memory_info().rss
peak, batches = opened, 0
for _ in torch.utils.data.DataLoader(cached, batch_size=32, shuffle=True, num_workers=0):
    batches += 1
    if batches % 200 == 0:
        peak = max(peak, process.memory_info().rss)
store_gib = cached.store.header.total_frames * cached.store.header.frame_bytes("observation.image") / 2**30
print(
    f"{cached.num_frames} frames in {batches} batches; RSS {before / 2**20:.0f} MB before the dataset, "
    f"{opened / 2**20:.0f} MB once open, {peak / 2**20:.0f} MB peak while reading every frame 9 times; "
    f"store {store_gib:.2f} GiB"
)
