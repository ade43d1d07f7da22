#!/usr/bin/env bash
# The README's "Your own dataset" commands on one dataset, verbatim, into one output folder.
#   bash scripts/experiments/own_dataset_chain.sh DATA_ROOT TEST_ROOT OUT [extra idbf-lr train flags]
# Each stage runs with OMP_NUM_THREADS=1 (two chains side by side on two cores); the last step writes the
# calibrated barrier to OUT/idbf_calibrated and its report (with the closed-loop check) to OUT/check.txt.
# FROM=wm_2|bc|idbf|check resumes a chain whose earlier stages are in OUT. IDBF_FLAGS (e.g.
# "--policy.density_quantile=0.25") go to the idbf stage alone: a variant of the barrier's recipe.
set -euo pipefail
data=$1; test_root=$2; out=$3; shift 3
export OMP_NUM_THREADS=1
last=checkpoints/last/pretrained_model
stages=(wm_1 wm_2 bc idbf check)
from=${FROM:-wm_1}
run() { for s in "${stages[@]}"; do [[ $s == "$from" ]] && return 0; [[ $s == "$1" ]] && return 1; done; }
if run wm_1; then idbf-lr train --policy.type latent_world_model --root "$data" --output-dir "$out/wm_1" "$@"; fi
if run wm_2; then
  idbf-lr train --policy.type latent_world_model --stage wm_2 --root "$data" --output-dir "$out/wm" \
    --init-from "$out/wm_1/$last" --test-root "$test_root" "$@"
fi
if run bc; then idbf-lr train --policy.type bc_density --root "$data" --output-dir "$out/bc" "$@"; fi
if run idbf; then
  idbf-lr train --policy.type idbf --root "$data" --output-dir "$out/idbf" \
    --init-from "$out/wm/$last" --bc-density "$out/bc/$last" --test-root "$test_root" "$@" ${IDBF_FLAGS:-} || true
fi
idbf-lr check --policy.path "$out/idbf/$last" --root "$test_root" --holdout-fraction 1.0 --calibrate \
  --output-dir "$out/idbf_calibrated" --save --closed-loop | tee "$out/check.txt" || true
