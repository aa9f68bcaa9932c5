#!/usr/bin/env bash
# The open issues' pending GPU figures that fit one device call (600 s), in order of age:
#   1. issue 29: scripted-demo success at D2 of Nut Assembly and Coffee Preparation (128 episodes
#      each, side by side; bench/fidelity_gpu.sh), bounded by FID_TIMEOUT (default 330 s);
#   2. issue 31: the residual RL loop's environment steps/s, compile time and memory on Threading
#      (bench/rl_throughput.py), bounded by RL_TIMEOUT (default 180 s).
# Results: OUT/fid/results.jsonl, OUT/rl.jsonl; logs beside them.
#
#   bash bench/pending_gpu.sh OUT
set -uo pipefail
out=${1:?usage: pending_gpu.sh OUT}
mkdir -p "$out"
STEP_TIMEOUT=${FID_TIMEOUT:-330} TASKS="nut_assembly coffee_preparation" \
  bash "$(dirname "$0")/fidelity_gpu.sh" "$out/fid" >"$out/fid.log" 2>&1
echo "fidelity: exit $?"
timeout "${RL_TIMEOUT:-180}" python3 "$(dirname "$0")/rl_throughput.py" --task threading \
  --envs 1024 4096 --batch 1024 --updates 4 --chunks 3 --out "$out/rl.jsonl" >"$out/rl.log" 2>&1
echo "rl throughput: exit $?"
cat "$out/fid/results.jsonl" "$out/rl.jsonl" 2>/dev/null
