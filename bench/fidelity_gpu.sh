#!/usr/bin/env bash
# Issue 29's GPU figures: the scripted demonstrator's D2 success of TASKS (default all five;
# DEMO_EPISODES, default 512, seed 0) and, with GEN=1, MimicGen-mode generation at D2 for
# Threading and Coffee (10 D0 source demos collected first by the same code, one batch of 512).
# At most MAX_JOBS (default 2) jobs compile side by side; they take turns on the card while timed
# (bench/_jobs.sh), each bounded by STEP_TIMEOUT seconds. Seven at once on an H200's 16 cores
# took longer than 470 s, none done. Results: OUT/results.jsonl, the card in OUT/card.txt, log
# tails in OUT/logs.txt. Two calls of the 600 s limit:
#
#   STEP_TIMEOUT=540 TASKS="threading coffee three_piece_assembly" bash bench/fidelity_gpu.sh OUT
#   STEP_TIMEOUT=540 TASKS="nut_assembly coffee_preparation" bash bench/fidelity_gpu.sh OUT
#   STEP_TIMEOUT=540 TASKS= GEN=1 bash bench/fidelity_gpu.sh OUT
set -uo pipefail
out=${1:?usage: fidelity_gpu.sh OUT}
mkdir -p "$out"
work=$(mktemp -d)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
out_final=$out
out=$work  # _jobs.sh's lock and logs go to the scratch folder; results are copied at the end
. "$(dirname "$0")/_jobs.sh"
export MAX_JOBS=${MAX_JOBS:-2}
for t in ${TASKS-threading coffee three_piece_assembly nut_assembly coffee_preparation}; do
  run "demo_$t" python3 bench/demo_success.py --task "$t" --variant D2 \
    --episodes "${DEMO_EPISODES:-512}"
done
if [[ ${GEN:-0} == 1 ]]; then
  for t in threading coffee; do
    # One deadline for the collection and the generation together.
    timeout "${STEP_TIMEOUT:-560}" bash -c "
      python3 -m rgen_jax.demos.collect --task $t --variant D0 --num 10 --batch 32 \
        --out $work/src_$t.hdf5 >$work/collect_$t.log 2>&1 &&
      python3 bench/gen_rates.py --task $t --mode mimicgen --source $work/src_$t.hdf5 \
        --batch 512 --work $work/gen_$t --lock $work/gpu.lock --out $work/results.jsonl \
        >$work/gen_$t.log 2>&1" &
    pids+=($!)
  done
fi
wait_all
status=$?
for f in "$work"/*.log; do echo "== $f"; tail -c 2000 "$f"; done >"$out_final/logs.txt"
cp "$work/results.jsonl" "$out_final/" 2>/dev/null
cat "$out_final/results.jsonl" 2>/dev/null
exit $status
