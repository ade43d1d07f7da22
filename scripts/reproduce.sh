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
if [ "$ENV" = driving ]; then
  # The shipped driving iDBF (docs/RESULTS.md, "A tracker with finite memory"): demonstrations with standing
  # starts, a predict-then-correct world model with the speed as a latent coordinate, a long-recursion stage,
  # then B on its frozen latents; the filter's latent remembers 40 frames and settles for 10 steps.
  REST="$WORK/data/idbf_driving_rest"
  idbf-lr collect --env driving --episodes 450 --seed 0 --repo-id local/idbf_driving_rest --root "$REST" \
    --demonstrator-option rest_start_fraction=0.5 --resume
  idbf-lr train --env driving --policy bc_density --root "$REST" --repo-id local/idbf_driving_rest \
    --output-dir "$WORK/train/driving_rest_bc" -- --policy.device=cpu --steps=800
  WM=(--policy.T_pred=4 --policy.N_dyn=2 --policy.w_state=1.0 --policy.w_one_step=1.0 --batch_size=16)
  idbf-lr train --env driving --policy latent_world_model --root "$REST" --repo-id local/idbf_driving_rest \
    --output-dir "$WORK/train/driving_wm_1" -- --policy.device=cpu --steps=1500 --policy.latent_dim=16 \
    --policy.proprio_state_indices=[3] --policy.proprio_in_latent=true --policy.encoder_prior=dynamics \
    --policy.w_one_step=1.0
  idbf-lr train --env driving --policy latent_world_model --root "$REST" --repo-id local/idbf_driving_rest \
    --output-dir "$WORK/train/driving_wm_2" --init-from "$WORK/train/driving_wm_1/checkpoints/001500/pretrained_model" \
    -- --policy.device=cpu "${WM[@]}" --policy.warmup_frames=8 --steps=3000
  idbf-lr train --env driving --policy latent_world_model --root "$REST" --repo-id local/idbf_driving_rest \
    --output-dir "$WORK/train/driving_wm_long" --init-from "$WORK/train/driving_wm_2/checkpoints/003000/pretrained_model" \
    -- --policy.device=cpu "${WM[@]}" --policy.warmup_frames=80 --steps=400 --save_freq=200
  idbf-lr train --env driving --policy idbf --root "$REST" --repo-id local/idbf_driving_rest \
    --output-dir "$WORK/train/driving_idbf" -- --policy.device=cpu --policy.warmup_frames=80 --batch_size=16 \
    --policy.world_model_path="$WORK/train/driving_wm_long/checkpoints/000400/pretrained_model" \
    --policy.bc_density_path="$WORK/train/driving_rest_bc/checkpoints/000800/pretrained_model" --steps=600 --save_freq=300
  IDBF="$WORK/train/driving_idbf/checkpoints/000300/pretrained_model"
  idbf-lr eval-model --env driving --policy "$IDBF" --root "$WORK/data/idbf_driving_test" \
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
