#!/usr/bin/env bash
# The measurements that fit a short device call (a few minutes): parallel jobs on one card that
# compile together and take turns while timed (bench/_jobs.sh), each bounded by STEP_TIMEOUT
# seconds. Results land in OUT/results.jsonl (one JSON line per job that finished), the tail of
# every job's log in OUT/logs.txt (three files in all, within what a device call brings back).
#
#   STEP_TIMEOUT=280 bash bench/short_gpu.sh OUT SOURCE_DIR   # SOURCE_DIR: {threading,coffee}_D0.hdf5
#
# - issue 4: generation success and speed of both modes for Threading and Coffee at D2, batch
#   512; planning throughput and success for Threading's first stage at batch 1024;
# - issue 6: the scripted demonstrator's D2 success for Three Piece Assembly, Nut Assembly and
#   Coffee Preparation, DEMO_EPISODES (256) episodes each.
set -uo pipefail
out=${1:?usage: short_gpu.sh OUT SOURCE_DIR}
src=${2:?usage: short_gpu.sh OUT SOURCE_DIR}
for f in threading_D0.hdf5 coffee_D0.hdf5; do
  [[ -f $src/$f ]] || { echo "error: $src/$f not found" >&2; exit 1; }
done
mkdir -p "$out"
work=$(mktemp -d)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
out_final=$out
out=$work  # _jobs.sh's lock and logs go to the scratch folder; results are copied at the end
. "$(dirname "$0")/_jobs.sh"
for task in threading coffee; do
  for mode in mimicgen skill; do
    run "gen_${task}_$mode" python3 bench/gen_rates.py --task "$task" --mode "$mode" \
      --source "$src/${task}_D0.hdf5" --batch 512 --work "$work/gen_${task}_$mode"
  done
done
run plan_threading python3 bench/plan_throughput.py --task threading \
  --source "$src/threading_D0.hdf5" --batch 1024 --repeats 2
for t in three_piece_assembly nut_assembly coffee_preparation; do
  run "demo_$t" python3 bench/demo_success.py --task "$t" --variant D2 \
    --episodes "${DEMO_EPISODES:-256}"
done
wait_all
status=$?
for f in "$work"/*.log; do echo "== $f"; tail -c 2500 "$f"; done >"$out_final/logs.txt"
cp "$work/results.jsonl" "$out_final/" 2>/dev/null
cat "$out_final/results.jsonl" 2>/dev/null
exit $status
