#!/usr/bin/env bash
# Reproduce docs/RESULTS.md for one env at the default CPU scale: collect, train, diagnose, evaluate.
# Usage: bash scripts/reproduce.sh nav|driving [work_dir]
# Run one training at a time (two torch processes on two cores slow each other ~20x). See docs/RESULTS.md.
set -euo pipefail
ENV=${1:?usage: reproduce.sh nav|driving [work_dir]}
WORK=${2:-outputs/reproduce}
export HF_HUB_OFFLINE=1 WANDB_MODE=disabled
if [ "$ENV" = nav ]; then EPISODES=3400; TEST_EPISODES=100; BC_STEP=001500; else EPISODES=450; TEST_EPISODES=45; BC_STEP=000800; fi

idbf-lr collect --env "$ENV" --episodes "$EPISODES" --seed 0 --workers 2 \
  --repo-id "local/idbf_$ENV" --root "$WORK/data/idbf_$ENV" --resume
idbf-lr collect --env "$ENV" --episodes "$TEST_EPISODES" --seed 1 \
  --repo-id "local/idbf_${ENV}_test" --root "$WORK/data/idbf_${ENV}_test" --resume

idbf-lr train --env "$ENV" --policy bc_density --root "$WORK/data/idbf_$ENV" --output-dir "$WORK/train/${ENV}_bc_density" \
  -- --policy.device=cpu
BC="$WORK/train/${ENV}_bc_density/checkpoints/$BC_STEP/pretrained_model"
# World model in two stages (stage 1: autoencoder + one-step dynamics on 2-frame sequences at batch 64;
# stage 2: multi-step dynamics), then B on the frozen world model. Per-env defaults live in idbf_lr/train.py.
idbf-lr train --env "$ENV" --policy latent_world_model --root "$WORK/data/idbf_$ENV" \
  --output-dir "$WORK/train/${ENV}_world_model_1" -- --policy.device=cpu
idbf-lr train --env "$ENV" --policy latent_world_model --root "$WORK/data/idbf_$ENV" \
  --output-dir "$WORK/train/${ENV}_world_model" \
  --init-from "$WORK/train/${ENV}_world_model_1/checkpoints/last/pretrained_model" \
  -- --policy.device=cpu --batch_size=16 --policy.T_pred=4 --policy.N_dyn=2 --steps=1500
idbf-lr train --env "$ENV" --policy idbf --root "$WORK/data/idbf_$ENV" --output-dir "$WORK/train/${ENV}_idbf" \
  -- --policy.device=cpu --policy.bc_density_path="$BC" \
  --policy.world_model_path="$WORK/train/${ENV}_world_model/checkpoints/last/pretrained_model"
IDBF="$WORK/train/${ENV}_idbf/checkpoints/last/pretrained_model"

idbf-lr eval-model --env "$ENV" --policy "$BC" --root "$WORK/data/idbf_${ENV}_test" --repo-id "local/idbf_${ENV}_test" \
  --holdout-fraction 1.0
idbf-lr eval-model --env "$ENV" --policy "$IDBF" --root "$WORK/data/idbf_${ENV}_test" --repo-id "local/idbf_${ENV}_test" \
  --holdout-fraction 1.0
idbf-lr eval-barrier --env "$ENV" --policy "$IDBF" --root "$WORK/data/idbf_${ENV}_test" \
  --repo-id "local/idbf_${ENV}_test" --holdout-fraction 1.0
# Choose the run-time margin b0 on validation episodes (seed 1000), then evaluate on seed 0 with it.
for B0 in 0 0.1 0.2 0.3 0.4; do
  idbf-lr eval --env "$ENV" --idbf "$IDBF" --methods idbf --episodes 20 --seed 1000 --b0 "$B0" \
    --output-dir "$WORK/eval_${ENV}_b0_$B0"
done
B0=${B0_CHOSEN:-0.3}  # the knee of collisions vs intervention above; docs/RESULTS.md shows ours
idbf-lr eval --env "$ENV" --idbf "$IDBF" --bc-density "$BC" --episodes 20 --seed 0 --b0 "$B0" --output-dir "$WORK/eval_$ENV"
