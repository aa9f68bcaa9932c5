#!/usr/bin/env bash
# The short GPU measurements of one device call, as parallel jobs on one card (timed sections
# take turns, bench/_jobs.sh), each bounded by STEP_TIMEOUT seconds; JSON lines and logs land
# in OUT.
#
#   STEP_TIMEOUT=480 bash bench/small_gpu.sh OUT SOURCE_DIR
#
# - Coffee skill-mode generation at D2, batch 512 (the planner's end_slack, issue 4);
# - Coffee planning throughput and success at batch 1024 (stage 0, D2);
# - Coffee Preparation's scripted demo at D2 over 512 episodes, and its generation at D2 in both
#   modes, batch 256 (issue 6).
set -uo pipefail
out=${1:?usage: small_gpu.sh OUT SOURCE_DIR}
src=${2:?usage: small_gpu.sh OUT SOURCE_DIR}
mkdir -p "$out"
. "$(dirname "$0")/_jobs.sh"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
run gen_coffee python3 bench/gen_rates.py --task coffee --mode skill \
  --source "$src/coffee_D0.hdf5" --batch 512 --work /tmp/gen_coffee
run demo_cp python3 bench/demo_success.py --task coffee_preparation --variant D2 --episodes 512
for mode in skill mimicgen; do
  run gen_cp_$mode python3 bench/gen_rates.py --task coffee_preparation --mode $mode \
    --source "$src/coffee_preparation_D0.hdf5" --batch 256 --work /tmp/gen_cp_$mode
done
run plan_coffee python3 bench/plan_throughput.py --task coffee \
  --source "$src/coffee_D0.hdf5" --batch 1024 --repeats 2
wait_all
status=$?
for f in "$out"/*.log; do echo "== $f"; tail -c 1200 "$f"; done
cat "$out/results.jsonl" 2>/dev/null
exit $status
