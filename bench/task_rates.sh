#!/usr/bin/env bash
# Per task on one GPU: scripted-demo success at D2, then 10 scripted D0 source demos and both
# generation modes at D2 from them; each task is its own chain of jobs beside the others.
#
#   bash bench/task_rates.sh OUT_DIR EPISODES TASK ...
#
# Appends JSON lines to OUT_DIR/results.jsonl (bench/demo_success.py and bench/gen_rates.py
# rows); logs in OUT_DIR/<task>.log. STEP_TIMEOUT (s) bounds every step.
set -uo pipefail
out=${1:?usage: task_rates.sh OUT_DIR EPISODES TASK ...}
episodes=${2:?usage: task_rates.sh OUT_DIR EPISODES TASK ...}
shift 2
mkdir -p "$out"
. "$(dirname "$0")/_gpu_env.sh"
gpu_check || exit 1
limit=${STEP_TIMEOUT:-560}
pids=()
for task in "$@"; do
  (
    timeout "$limit" python3 bench/demo_success.py --task "$task" --variant D2 \
      --episodes "$episodes" --out "$out/results.jsonl" &
    src="$out/${task}_D0.hdf5"
    timeout "$limit" python3 -m rgen_jax.demos --task "$task" --num 10 --variant D0 \
      --batch 32 --no-cameras --overwrite --out "$src" &&
      for mode in skill mimicgen; do
        timeout "$limit" python3 bench/gen_rates.py --task "$task" --mode "$mode" --source "$src" \
          --batch "$episodes" --work "$out/work_${task}_$mode" --out "$out/results.jsonl" &
      done
    wait
  ) >"$out/$task.log" 2>&1 &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
exit $status
