#!/usr/bin/env bash
# A trained LeRobot policy, unfiltered and filtered, in distribution and under each shift, at several margins:
#   bash scripts/experiments/learned_policy_eval.sh ENV POLICY IDBF SEED EPISODES OUT "B0 ..." "SHIFT ..." [eval flags...]
# The first B0 runs beside the unfiltered policy (--methods base idbf), the others filtered only (the
# unfiltered runs do not depend on b0). SHIFT "none" is in distribution; any other word is an --shift value
# (actuator_bias=0.1,0) or an env option prefixed with "env:" (env:goal_inside_fraction=0.0). Extra flags go
# to every idbf-lr eval (e.g. --env-option goal_inside_fraction=1.0). Each run writes OUT/<shift>_b<b0>/.
set -euo pipefail
env=$1; policy=$2; idbf=$3; seed=$4; episodes=$5; out=$6; margins=$7; shifts=$8; shift 8
export OMP_NUM_THREADS=1
mkdir -p "$out"
for shift_name in $shifts; do
  first=1
  for b0 in $margins; do
    methods="idbf"; [ "$first" = 1 ] && methods="base idbf"; first=0
    flags=()
    case "$shift_name" in
      none) ;;
      env:*) flags+=(--env-option "${shift_name#env:}") ;;
      *) flags+=(--shift "$shift_name") ;;
    esac
    run="$out/${shift_name//[:=,]/_}_b$b0"
    # shellcheck disable=SC2086
    idbf-lr eval --env "$env" --policy.path "$policy" --idbf "$idbf" --methods $methods --b0 "$b0" \
      --episodes "$episodes" --seed "$seed" "$@" "${flags[@]}" --output-dir "$run" > "$run.log" 2>&1
  done
done
