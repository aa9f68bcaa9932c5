#!/usr/bin/env bash
# Scripted-demo success of every task at D0 and D2, and Coffee's pad-pod contact sweep, on one GPU.
#
#   bash bench/demo_sweep.sh OUT_DIR [EPISODES]
#
# Runs the jobs as parallel processes (compilation is CPU-bound, the rollouts are small), each
# with a slice of GPU memory, and appends one JSON line per (task, variant, setting) to
# OUT_DIR/demo_success.jsonl. Timings from parallel jobs are not throughput figures.
set -euo pipefail
out=${1:?usage: demo_sweep.sh OUT_DIR [EPISODES]}
n=${2:-512}
mkdir -p "$out"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.12
log="$out/demo_success.jsonl"
trap 'rm -f tasks/coffee/.sweep_*.xml' EXIT

declare -A pads=(
  [c4_tc004]='condim="4" friction="2 2 0.01 0.0001 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"'
  [c3_tc004]='condim="3" friction="2 2 0.005 0.0001 0.0001" solref="0.004 1" solimp="0.95 0.99 0.001"'
  [c3_tc010]='condim="3" friction="2 2 0.005 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"'
  [c4_tc010]='condim="4" friction="2 2 0.01 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"'
)
pids=()
python3 bench/demo_success.py --task threading --variant D0 D2 --episodes "$n" --tag default \
  --out "$log" >"$out/threading.log" 2>&1 &
pids+=($!)
for tag in "${!pads[@]}"; do
  # The scene includes ../common/*.xml, so variants are written beside the real one.
  scene="tasks/coffee/.sweep_$tag.xml"
  python3 -c "import sys; sys.path.insert(0, 'tasks/coffee'); import make_scene, pathlib; \
pathlib.Path(sys.argv[1]).write_text(make_scene.scene(sys.argv[2]))" "$scene" "${pads[$tag]}"
  python3 bench/demo_success.py --task coffee --variant D0 D2 --episodes "$n" --scene "$scene" \
    --tag "pads_$tag" --out "$log" >"$out/coffee_$tag.log" 2>&1 &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
exit $status
