#!/usr/bin/env bash
# Generation success rates and speed of both modes for Threading and Coffee at D2 on one GPU,
# from given source files, as parallel jobs that compile together and take turns on the card
# (bench/gen_rates.py holds OUT_DIR/gpu.lock around its timed batches).
#
#   bash bench/datagen_rates.sh SRC_DIR OUT_DIR [BATCH] [BATCHES]
#
# SRC_DIR holds <task>_D0.hdf5 (python -m rgen_jax.demos --no-cameras ...). Appends one
# JSON line per (task, mode) to OUT_DIR/results.jsonl; logs in OUT_DIR/gen_<task>_<mode>.log.
set -uo pipefail
src=${1:?usage: datagen_rates.sh SRC_DIR OUT_DIR [BATCH] [BATCHES]}
out=${2:?usage: datagen_rates.sh SRC_DIR OUT_DIR [BATCH] [BATCHES]}
batch=${3:-512}
batches=${4:-1}
mkdir -p "$out"
. "$(dirname "$0")/_gpu_env.sh"
gpu_check || exit 1
pids=()
for task in threading coffee; do
  for mode in mimicgen skill; do
    timeout "${STEP_TIMEOUT:-560}" python3 bench/gen_rates.py --task "$task" --mode "$mode" \
      --source "$src/${task}_D0.hdf5" --batch "$batch" --batches "$batches" \
      --lock "$out/gpu.lock" --out "$out/results.jsonl" >"$out/gen_${task}_${mode}.log" 2>&1 &
    pids+=($!)
  done
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
exit $status
