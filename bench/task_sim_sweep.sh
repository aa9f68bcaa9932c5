#!/usr/bin/env bash
# Task-scene simulation throughput on one GPU, the physics settings that could speed it up, and
# the scripted-demo success those settings keep (docs/architecture.md: a cheaper setting becomes
# a default only once the demos keep their success rates).
#
#   bash bench/task_sim_sweep.sh OUT_DIR [BATCH] [EPISODES]
#
# All jobs compile in parallel (CPU-bound); each takes OUT_DIR/gpu.lock around its timed section,
# so the timings never share the card. Appends JSON lines to OUT_DIR/task_sim.jsonl.
set -uo pipefail
out=${1:?usage: task_sim_sweep.sh OUT_DIR [BATCH] [EPISODES]}
batch=${2:-4096}
episodes=${3:-512}
mkdir -p "$out"
# Eight processes: allocate on demand (a preallocated tenth of the card each ran out of memory).
export XLA_PYTHON_CLIENT_PREALLOCATE=false XLA_CLIENT_MEM_FRACTION=${XLA_CLIENT_MEM_FRACTION:-0.95}
lock="$out/gpu.lock"
log="$out/task_sim.jsonl"
fast=(--substeps 10 --timestep 0.005)
pids=()
sim() {  # name, sim_throughput args...
  local name=$1; shift
  python3 bench/sim_throughput.py --batch "$batch" --render off --unroll 10 --calls 2 \
    --lock "$lock" --out "$log" "$@" >"$out/$name.log" 2>&1 &
  pids+=($!)
}
demo() {  # name, demo_success args...
  local name=$1; shift
  python3 bench/demo_success.py --episodes "$episodes" --lock "$lock" --out "$log" "$@" \
    >"$out/$name.log" 2>&1 &
  pids+=($!)
}
sim threading_default --task threading
sim threading_10x5 --task threading "${fast[@]}"
sim coffee_default --task coffee
sim coffee_10x5 --task coffee "${fast[@]}"
sim coffee_pairs24 --task coffee --numeric max_geom_pairs=24
sim threading_pyramidal --task threading --cone pyramidal
sim coffee_pyramidal --task coffee --cone pyramidal
sim coffee_10x5_pairs24 --task coffee "${fast[@]}" --numeric max_geom_pairs=24
demo demo_threading_10x5 --task threading --variant D2 "${fast[@]}" --tag 10x5ms
demo demo_coffee_10x5 --task coffee --variant D2 "${fast[@]}" --tag 10x5ms
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
exit $status
