#!/usr/bin/env bash
# The short GPU measurements of one device call, as parallel jobs on one card, each bounded by
# LIMIT seconds; JSON lines and logs land in OUT.
#
#   bash bench/small_gpu.sh OUT LIMIT SOURCE_DIR
#
# - Coffee skill-mode generation at D2, batch 512 (the planner's end_slack, issue 4);
# - Coffee planning throughput and success at batch 1024 (stage 0, D2);
# - Coffee Preparation's scripted demo at D2 over 512 episodes (issue 6).
set -uo pipefail
out=${1:?usage: small_gpu.sh OUT LIMIT SOURCE_DIR}
limit=${2:?usage: small_gpu.sh OUT LIMIT SOURCE_DIR}
src=${3:?usage: small_gpu.sh OUT LIMIT SOURCE_DIR}
mkdir -p "$out"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.95}
export XLA_CLIENT_MEM_FRACTION=${XLA_CLIENT_MEM_FRACTION:-$XLA_PYTHON_CLIENT_MEM_FRACTION}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
timeout "$limit" python3 bench/gen_rates.py --task coffee --mode skill --source "$src/coffee_D0.hdf5" \
  --batch 512 --work /tmp/gen_coffee --out "$out/results.jsonl" >"$out/gen_coffee.log" 2>&1 &
timeout "$limit" python3 bench/plan_throughput.py --task coffee --source "$src/coffee_D0.hdf5" \
  --batch 1024 --repeats 2 --out "$out/results.jsonl" >"$out/plan_coffee.log" 2>&1 &
timeout "$limit" python3 bench/demo_success.py --task coffee_preparation --variant D2 \
  --episodes 512 --out "$out/results.jsonl" >"$out/demo_cp.log" 2>&1 &
wait
for f in "$out"/*.log; do echo "== $f"; tail -c 1200 "$f"; done
cat "$out/results.jsonl" 2>/dev/null
