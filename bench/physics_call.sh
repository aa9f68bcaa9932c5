#!/usr/bin/env bash
# One device call of issue 33's measurements (bench/physics_gpu.sh), bounded to fit 600 s:
# TASK's current scene against max_contact_points caps CAPS (default: the census's candidates
# for TASK, docs/benchmarks.md: lower caps where slots go unused, higher ones where the cap is
# full and drops contacts), 4096-environment throughput and 512-episode D2 demo success each.
#
#   bash bench/physics_call.sh OUT threading
set -uo pipefail
out=${1:?usage: physics_call.sh OUT TASK}
task=${2:?usage: physics_call.sh OUT TASK}
declare -A default_caps=([threading]="24 20" [coffee]="36 32" [three_piece_assembly]="48 56"
                         [nut_assembly]="40 48" [coffee_preparation]="32")
settings="base="
for c in ${CAPS:-${default_caps[$task]}}; do
  settings+=" cap$c=--numeric,max_contact_points=$c"
done
SETTINGS=$settings TASKS=$task STEP_TIMEOUT=${STEP_TIMEOUT:-520} \
  bash "$(dirname "$0")/physics_gpu.sh" "$out"
