"""Copy an idbf checkpoint and store in the copy the demonstration bank of the ``"data"`` fallback, built as
``idbf-lr check --calibrate`` builds it (the held-out episodes' latents and actions, the off-data test's
metric) but whatever the report says, and without touching the margin: for experiments on checkpoints whose
report fails or that were calibrated before the bank existed.

    python scripts/experiments/add_demonstration_bank.py --idbf outputs/units/road/idbf/checkpoints/last/pretrained_model \
        --root data/idbf_road_test --holdout-fraction 1.0 --output-dir outputs/units/road/idbf_bank
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import torch

from idbf_lr.data.collect import dataset_repo_id
from idbf_lr.eval.barrier import load_episodes
from idbf_lr.eval.demonstration_bank import write_demonstration_bank
from idbf_lr.eval.trust import barrier_figures, demonstration_bank
from idbf_lr.policies.idbf.demonstration_bank import DemonstrationBank
from idbf_lr.policies.loading import load_policy
from idbf_lr.splits import split_episodes


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--idbf", required=True, help="idbf checkpoint folder")
    parser.add_argument("--root", required=True, help="the dataset the trust report holds episodes out of")
    parser.add_argument("--holdout-fraction", type=float, default=0.1, help="1.0: all of a separate test set")
    parser.add_argument("--max-episodes", type=int, default=40, help="held-out episodes (the report's 40)")
    parser.add_argument("--output-dir", required=True, help="a new folder for the copy")
    parser.add_argument(
        "--bank-root",
        help="build the bank from this dataset's first --bank-episodes episodes instead (the training data)",
    )
    parser.add_argument("--bank-episodes", type=int, default=200)
    parser.add_argument(
        "--metric",
        choices=("prediction", "std"),
        default="std",
        help="each latent coordinate's length: its spread over the bank's latents (what check --calibrate "
        "stores) or the world model's prediction error on it (the off-data test's metric)",
    )
    args = parser.parse_args()
    output = Path(args.output_dir)
    if output.exists() and any(output.iterdir()):
        raise SystemExit(f"--output-dir {output} is not empty")
    torch.set_grad_enabled(False)
    policy = load_policy(args.idbf, ("idbf",), processors=False).policy.eval()
    repo_id = dataset_repo_id(args.root)
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(repo_id, root=args.root)
    held = split_episodes(meta.total_episodes, args.holdout_fraction).held_out[-args.max_episodes :]
    episodes = load_episodes(repo_id, args.root, held, policy.config.image_key, policy.config.state_key)
    figures = barrier_figures(policy, episodes, max_starts=256)  # only the latents and the metric are used
    bank = demonstration_bank(policy, episodes, figures)
    if args.bank_root:
        from idbf_lr.eval.demonstration_bank import bank_from_episodes
        from idbf_lr.filters.latent import track_sequence

        bank_repo = dataset_repo_id(args.bank_root)
        bank_episodes = load_episodes(
            bank_repo,
            args.bank_root,
            list(range(args.bank_episodes)),
            policy.config.image_key,
            policy.config.state_key,
        )
        proprio = bool(getattr(policy, "uses_proprio", False))
        latents = [
            track_sequence(
                policy, e.images, e.actions, e.states if proprio else None, policy.filter_memory_frames
            )
            for e in bank_episodes
        ]
        bank = bank_from_episodes(
            latents, [e.actions for e in bank_episodes], settle_steps=int(policy.filter_settle_steps)
        )
    if args.metric == "prediction":
        bank = DemonstrationBank(bank.latents, bank.actions, figures["off_data_test_values"].scale)
    shutil.copytree(args.idbf, output, dirs_exist_ok=True)
    write_demonstration_bank(output, bank)
    print(f"{output}: a demonstration bank of {bank.size} pairs from {len(episodes)} episodes of {args.root}")


if __name__ == "__main__":
    main()
