#!/usr/bin/env bash
# The first device call of a session, detached so that later calls poll it: Table 1 for
# Threading and Coffee (bench/table1.sh, 500 episodes) beside the 512-episode D2 scripted-demo
# success of Three Piece Assembly, Nut Assembly and Coffee Preparation (issue 6). Coffee's
# pipeline runs after Threading's on every card: side by side on an H200 both failed to allocate
# (Threading 54.2 GB, then 67.9 GB while it evaluated, Coffee 11.0 GB).
#
#   bash bench/first_call.sh SOURCE_DIR     # SOURCE_DIR holds threading_D0.hdf5, coffee_D0.hdf5
#   DEMO_EPISODES=256 bash bench/first_call.sh SOURCE_DIR   # fewer demo episodes (default 512)
#   bash bench/table1_poll.sh runs/table1 SECONDS $OUT; cp runs/demo* $OUT/   # each call after
#
# Logs: runs/table1/<task>.log, runs/demo_<task>.log; demo results: runs/demo.jsonl.
set -uo pipefail
src=${1:?usage: first_call.sh SOURCE_DIR}
for f in threading_D0.hdf5 coffee_D0.hdf5; do
  [[ -f $src/$f ]] || { echo "error: $src/$f not found" >&2; exit 1; }
done
card=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -n 1)
echo "card: ${card:-none}"
after=after=threading,
mkdir -p runs
setsid bash "$(dirname "$0")/table1.sh" runs/table1 500 \
  "threading:source=$src/threading_D0.hdf5" \
  "coffee:${after}gen_batch=1536,source=$src/coffee_D0.hdf5" >runs/table1.out 2>&1 </dev/null &
(
  . "$(dirname "$0")/_gpu_env.sh"
  for t in three_piece_assembly nut_assembly coffee_preparation; do
    setsid timeout 1500 python3 bench/demo_success.py --task "$t" --variant D2 \
      --episodes "${DEMO_EPISODES:-512}" --lock runs/demo.lock --out runs/demo.jsonl \
      >"runs/demo_$t.log" 2>&1 </dev/null &
  done
)
sleep 3
echo "started: Table 1 (runs/table1), demo success (runs/demo_*.log)"
