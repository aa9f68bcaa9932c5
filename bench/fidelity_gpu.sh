#!/usr/bin/env bash
# Issue 29's GPU figures: the scripted demonstrator's D2 success of TASKS (default all five;
# DEMO_EPISODES, default 128, seed 0) and, with GEN=1, MimicGen-mode generation at D2 for
# Threading and Coffee (10 D0 source demos collected first by the same code, one batch of 512).
# At most MAX_JOBS (default 2) jobs compile side by side; they take turns on the card while timed
# (bench/_jobs.sh), each bounded by STEP_TIMEOUT seconds. On an H200 one 128-episode D2 run takes
# 55-65 s to compile and 70-160 s to roll out. Results go to OUT/results.jsonl as each job ends
# (a call cut off at its limit keeps what finished), logs to OUT/NAME.log, the card to
# OUT/card.txt. Three calls of the 600 s limit:
#
#   STEP_TIMEOUT=540 TASKS="threading coffee three_piece_assembly" bash bench/fidelity_gpu.sh OUT
#   STEP_TIMEOUT=540 TASKS="nut_assembly coffee_preparation" bash bench/fidelity_gpu.sh OUT
#   STEP_TIMEOUT=540 TASKS= GEN=1 bash bench/fidelity_gpu.sh OUT
set -uo pipefail
out=${1:?usage: fidelity_gpu.sh OUT}
mkdir -p "$out"
work=$(mktemp -d)
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
. "$(dirname "$0")/_jobs.sh"
export MAX_JOBS=${MAX_JOBS:-2}
for t in ${TASKS-threading coffee three_piece_assembly nut_assembly coffee_preparation}; do
  run "demo_$t" python3 bench/demo_success.py --task "$t" --variant D2 \
    --episodes "${DEMO_EPISODES:-128}"
done
if [[ ${GEN:-0} == 1 ]]; then
  for t in threading coffee; do
    # One deadline for the collection and the generation together.
    timeout "${STEP_TIMEOUT:-560}" bash -c "
      python3 -m rgen_jax.demos --task $t --variant D0 --num 10 --batch 32 \
        --out $work/src_$t.hdf5 >$out/collect_$t.log 2>&1 &&
      python3 bench/gen_rates.py --task $t --mode mimicgen --source $work/src_$t.hdf5 \
        --batch 512 --work $work/gen_$t --lock $out/gpu.lock --out $out/results.jsonl \
        >$out/gen_$t.log 2>&1" &
    pids+=($!)
  done
fi
wait_all
status=$?
cat "$out/results.jsonl" 2>/dev/null
exit $status
