#!/usr/bin/env bash
# Reproduce docs/RESULTS.md for one env at the default CPU scale: collect, train, diagnose, evaluate.
# Usage: bash scripts/reproduce.sh nav|driving [work_dir]
# nav: ~17 min collection (2 workers), ~2 min BC density... see docs/RESULTS.md for measured times.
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
idbf-lr train --env "$ENV" --policy idbf --root "$WORK/data/idbf_$ENV" --output-dir "$WORK/train/${ENV}_idbf" \
  -- --policy.device=cpu --save_freq=200 --policy.bc_density_path="$BC"
IDBF="$WORK/train/${ENV}_idbf/checkpoints/last/pretrained_model"

idbf-lr eval-model --env "$ENV" --policy "$BC" --root "$WORK/data/idbf_${ENV}_test" --repo-id "local/idbf_${ENV}_test" \
  --holdout-fraction 1.0
idbf-lr eval-model --env "$ENV" --policy "$IDBF" --root "$WORK/data/idbf_${ENV}_test" --repo-id "local/idbf_${ENV}_test" \
  --holdout-fraction 1.0
idbf-lr eval-barrier --env "$ENV" --policy "$IDBF" --root "$WORK/data/idbf_${ENV}_test" \
  --repo-id "local/idbf_${ENV}_test" --holdout-fraction 1.0
idbf-lr eval --env "$ENV" --idbf "$IDBF" --bc-density "$BC" --episodes 20 --seed 0 --output-dir "$WORK/eval_$ENV"
