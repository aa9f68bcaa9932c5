#!/usr/bin/env bash
# Where the task scenes' physics step spends its time under the default and cheaper solver
# settings (bench/step_profile.py), and whether the scripted demos keep their D2 success under
# the pyramidal cone (bench/demo_success.py). Parallel jobs, timed under OUT_DIR/gpu.lock.
#
#   bash bench/step_profile_sweep.sh OUT_DIR [BATCH] [EPISODES]
#
# Appends JSON lines to OUT_DIR/results.jsonl; logs in OUT_DIR/profile_*.log, demo_*.log.
set -uo pipefail
out=${1:?usage: step_profile_sweep.sh OUT_DIR [BATCH] [EPISODES]}
batch=${2:-4096}
episodes=${3:-256}
mkdir -p "$out"
source "$(dirname "$0")/_jobs.sh"
run profile_default python3 bench/step_profile.py --batch "$batch"
run profile_pyramidal python3 bench/step_profile.py --batch "$batch" --cone pyramidal
run profile_cg python3 bench/step_profile.py --batch "$batch" --solver cg
for task in threading coffee; do
  run "demo_${task}_pyramidal" python3 bench/demo_success.py --task "$task" --variant D2 \
    --episodes "$episodes" --cone pyramidal --tag pyramidal
done
wait_all
