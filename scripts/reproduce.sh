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
# World model first on 2-frame sequences at batch 64 (the latent must encode the robot before a barrier can
# separate anything), then the iDBF warm-started from it.
idbf-lr train --env "$ENV" --policy latent_world_model --root "$WORK/data/idbf_$ENV" \
  --output-dir "$WORK/train/${ENV}_world_model" -- --policy.device=cpu --steps=1000 --batch_size=64 \
  --policy.T_pred=1 --policy.N_dyn=1 --policy.encoder_type=spatial_softmax '--policy.conv_channels=[16,32]' --save_freq=250
idbf-lr train --env "$ENV" --policy idbf --root "$WORK/data/idbf_$ENV" --output-dir "$WORK/train/${ENV}_idbf" \
  -- --policy.device=cpu --steps=1200 --save_freq=200 --policy.num_candidates=32 --policy.density_threshold=0.5 \
  --policy.w_unsafe=2.0 --policy.bc_density_path="$BC" \
  --policy.world_model_path="$WORK/train/${ENV}_world_model/checkpoints/last/pretrained_model"
IDBF="$WORK/train/${ENV}_idbf/checkpoints/last/pretrained_model"

idbf-lr eval-model --env "$ENV" --policy "$BC" --root "$WORK/data/idbf_${ENV}_test" --repo-id "local/idbf_${ENV}_test" \
  --holdout-fraction 1.0
idbf-lr eval-model --env "$ENV" --policy "$IDBF" --root "$WORK/data/idbf_${ENV}_test" --repo-id "local/idbf_${ENV}_test" \
  --holdout-fraction 1.0
idbf-lr eval-barrier --env "$ENV" --policy "$IDBF" --root "$WORK/data/idbf_${ENV}_test" \
  --repo-id "local/idbf_${ENV}_test" --holdout-fraction 1.0
idbf-lr eval --env "$ENV" --idbf "$IDBF" --bc-density "$BC" --episodes 20 --seed 0 --output-dir "$WORK/eval_$ENV"
