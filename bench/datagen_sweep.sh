#!/usr/bin/env bash
# Issue 3/4 measurements for one task on one GPU, one step after another (timings are sequential):
#   1. collect 10 source demos at D0 with both cameras (wall time = "collection time for 10 demos");
#   2. plans/s and planning success at batch 1024 (bench/plan_throughput.py);
#   3. generate NUM demos at D2 in mimicgen mode, then in skill mode (time to NUM, success rates).
#
#   bash bench/datagen_sweep.sh TASK OUT_DIR [NUM] [BATCH]
#
# Writes OUT_DIR/<task>_*.log, <task>_*.stats.json and appends to OUT_DIR/bench.jsonl.
set -uo pipefail
task=${1:?usage: datagen_sweep.sh TASK OUT_DIR [NUM] [BATCH]}
out=${2:?usage: datagen_sweep.sh TASK OUT_DIR [NUM] [BATCH]}
num=${3:-1000}
batch=${4:-2048}
work=${WORK:-/tmp/rgen_sweep}
mkdir -p "$out" "$work"
export PYTHONUNBUFFERED=1
src="$work/${task}_src_D0.hdf5"
timed() {  # name, command...: runs it, appends {"bench": "wall", name, seconds, rc} to bench.jsonl
  local name=$1; shift
  local t0=$EPOCHREALTIME
  timeout "${STEP_TIMEOUT:-300}" "$@" >"$out/${task}_${name}.log" 2>&1
  local rc=$?
  python3 -c "import json,sys; print(json.dumps({'bench':'wall','task':sys.argv[1],'step':sys.argv[2],'seconds':round(float(sys.argv[3]),1),'rc':int(sys.argv[4])}))" \
    "$task" "$name" "$(python3 -c "import sys; print(float(sys.argv[2]) - float(sys.argv[1]))" "$t0" "$EPOCHREALTIME")" "$rc" | tee -a "$out/bench.jsonl"
  return $rc
}
timed collect python3 -m rgen_jax.demos --task "$task" --num 10 --variant D0 --batch 16 \
  --out "$src" --overwrite || exit 1
timed plan python3 bench/plan_throughput.py --task "$task" --source "$src" --variant D2 \
  --batch 1024 --out "$out/bench.jsonl"
for mode in mimicgen skill; do
  timed "gen_$mode" python3 -m rgen_jax.datagen --task "$task" --source "$src" --num "$num" \
    --variant D2 --mode "$mode" --batch "$batch" --out "$work/${task}_${mode}.hdf5" --overwrite \
    --no-resume
  cp "$work/${task}_${mode}.stats.json" "$out/${task}_${mode}.stats.json" 2>/dev/null
done
exit 0
