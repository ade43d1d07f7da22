#!/usr/bin/env bash
# Reproduce docs/RESULTS.md for one env at the default CPU scale: collect the datasets and train the stages of
# idbf_lr/recipes.py that the shipped policies come from, then diagnose and evaluate.
# Usage: bash scripts/reproduce.sh nav|driving [work_dir]
# Run one training at a time (two torch processes on two cores slow each other ~20x). See docs/RESULTS.md.
# tests/test_recipes.py checks that the collections and stages below are the recipes'.
set -euo pipefail
ENV=${1:?usage: reproduce.sh nav|driving [work_dir]}
WORK=${2:-outputs/reproduce}
export HF_HUB_OFFLINE=1 WANDB_MODE=disabled

collect() {  # collect NAME FLAGS...: a collection into $WORK/data/NAME
  local name=$1
  shift
  idbf-lr collect "$@" --repo-id "local/$name" --root "$WORK/data/$name" --resume
}
train() {  # train POLICY STAGE DATASET [FLAGS...]: one stage of $ENV's recipes into $WORK/train/${ENV}_STAGE
  local policy=$1 stage=$2 data=$3
  shift 3
  idbf-lr train --env "$ENV" --policy.type "$policy" --stage "$stage" --root "$WORK/data/$data" \
    --repo-id "local/$data" --output-dir "$WORK/train/${ENV}_$stage" "$@"
}
ckpt() {  # ckpt STAGE: the last checkpoint of a stage trained above
  echo "$WORK/train/${ENV}_$1/checkpoints/last/pretrained_model"
}

# Nav: the BC density; the world model in two stages (autoencoder + one-step dynamics, then multi-step);
# B on the frozen world model, then two fine-tunes of B on the first 1000 episodes.
stages_nav() {
  collect idbf_nav --env nav --episodes 3400 --seed 0 --workers 2
  collect idbf_nav_1000 --env nav --episodes 1000 --seed 0 --workers 2
  collect idbf_nav_test --env nav --episodes 100 --seed 1
  train bc_density bc idbf_nav
  train latent_world_model wm_1 idbf_nav
  train latent_world_model wm_2 idbf_nav --init-from "$(ckpt wm_1)"
  train idbf idbf idbf_nav --init-from "$(ckpt wm_2)" --bc-density "$(ckpt bc)"
  train idbf idbf_ratio idbf_nav_1000 --init-from "$(ckpt idbf)" --bc-density "$(ckpt bc)"
  train idbf idbf_support idbf_nav_1000 --init-from "$(ckpt idbf_ratio)" --bc-density "$(ckpt bc)"
}

# Driving: the BC baseline on the plain demonstrations; the iDBF's BC density and world model on demonstrations
# with standing starts (a latent holding the measured speed that predicts before it corrects, then 9-frame
# windows, then a long recursion), and B on the frozen long-recursion world model.
stages_driving() {
  collect idbf_driving --env driving --episodes 450 --seed 0 --workers 2
  collect idbf_driving_rest --env driving --episodes 450 --seed 0 --demonstrator-option rest_start_fraction=0.5 \
    --workers 2
  collect idbf_driving_test --env driving --episodes 45 --seed 1
  train bc_density bc idbf_driving
  train bc_density bc_rest idbf_driving_rest
  train latent_world_model wm_1 idbf_driving_rest
  train latent_world_model wm_2 idbf_driving_rest --init-from "$(ckpt wm_1)"
  train latent_world_model wm_long idbf_driving_rest --init-from "$(ckpt wm_2)"
  train idbf idbf idbf_driving_rest --init-from "$(ckpt wm_long)" --bc-density "$(ckpt bc_rest)"
}

case "$ENV" in
  nav) stages_nav ;;
  driving) stages_driving ;;
  *) echo "usage: reproduce.sh nav|driving [work_dir]" >&2; exit 2 ;;
esac
BC=$(ckpt bc)

if [ "$ENV" = driving ]; then
  # The filter's latent remembers 40 frames and settles for 10 steps (the checkpoint's defaults, also passed).
  IDBF=$(ckpt idbf)
  idbf-lr eval-model --policy.path "$IDBF" --root "$WORK/data/idbf_driving_test" \
    --repo-id local/idbf_driving_test --holdout-fraction 1.0 --prediction-check --warmup 20 --memory-frames 40
  TRACKER=(--memory-frames 40 --settle-steps 10)
  for B0 in 0.1 0.15 0.16 0.17 0.2; do
    idbf-lr eval --env driving --idbf "$IDBF" --methods idbf --episodes 20 --seed 1000 --b0 "$B0" "${TRACKER[@]}" \
      --output-dir "$WORK/eval_driving_b0_$B0"
  done
  B0=${B0_CHOSEN:-0.16}  # the lowest margin without a collision on the validation episodes; docs/RESULTS.md
  idbf-lr eval --env driving --idbf "$IDBF" --bc-density "$BC" --episodes 20 --seed 0 --b0 "$B0" "${TRACKER[@]}" \
    --output-dir "$WORK/eval_driving"
  exit 0
fi

IDBF=$(ckpt idbf_support)
idbf-lr eval-model --policy.path "$BC" --root "$WORK/data/idbf_${ENV}_test" --repo-id "local/idbf_${ENV}_test" \
  --holdout-fraction 1.0
idbf-lr eval-model --policy.path "$IDBF" --root "$WORK/data/idbf_${ENV}_test" --repo-id "local/idbf_${ENV}_test" \
  --holdout-fraction 1.0
idbf-lr eval-barrier --env "$ENV" --policy.path "$IDBF" --root "$WORK/data/idbf_${ENV}_test" \
  --repo-id "local/idbf_${ENV}_test" --holdout-fraction 1.0
# Choose the run-time margin b0 on validation episodes (seed 1000), then evaluate on seed 0 with it.
for B0 in 0 0.1 0.2 0.3 0.4; do
  idbf-lr eval --env "$ENV" --idbf "$IDBF" --methods idbf --episodes 20 --seed 1000 --b0 "$B0" \
    --output-dir "$WORK/eval_${ENV}_b0_$B0"
done
B0=${B0_CHOSEN:-0.3}  # the knee of collisions vs intervention above; docs/RESULTS.md shows ours
idbf-lr eval --env "$ENV" --idbf "$IDBF" --bc-density "$BC" --episodes 20 --seed 0 --b0 "$B0" --output-dir "$WORK/eval_$ENV"
