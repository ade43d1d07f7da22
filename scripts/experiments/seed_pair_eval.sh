#!/usr/bin/env bash
# A second training seed against the first, as a user would compare them: the report with --against (both
# reports, the closed loop included), then the second seed's filter in the simulator on validation seeds.
#   bash scripts/experiments/seed_pair_eval.sh ENV FIRST SECOND TEST_ROOT OUT [units_eval flags...]
# FIRST, SECOND: calibrated copies (idbf-lr check --calibrate); OUT: a file prefix. The units_eval flags
# (--keep-state, --variants ...) are the ones the first seed was evaluated with. CHECK_FLAGS adds check flags
# (e.g. "--fallback data").
set -euo pipefail
env=$1; first=$2; second=$3; test_root=$4; out=$5; shift 5
export OMP_NUM_THREADS=1
# shellcheck disable=SC2086
idbf-lr check --policy.path "$first" --root "$test_root" --holdout-fraction 1.0 --closed-loop \
  --against "$second" --allow-failed-check ${CHECK_FLAGS:-} > "$out.against.txt" 2> "$out.against.err" || true
python scripts/experiments/units_eval.py --env "$env" --idbf "$second" --episodes 20 --seed 1000 "$@" \
  > "$out.val.jsonl" 2> "$out.val.err"
