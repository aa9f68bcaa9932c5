#!/usr/bin/env bash
# Every pending GPU measurement of the open issues, in priority order, each bounded in time, as
# one device call: JSON lines appended to OUT/results.jsonl (copy the new ones to docs/bench/),
# each job's log in OUT/<job>.log, the card in OUT/card.txt. A job starts only while the whole
# queue's deadline (QUEUE_S seconds, default 540: a 600 s device call) leaves it its own bound;
# FROM=N starts at job N (the next call of a queue that ran out of time; a generation job needs
# the source job before it, so a later call starts at that source job).
#
#   bash bench/gpu_queue.sh OUT                  # everything pending, highest priority first
#   QUEUE_S=540 FROM=11 bash bench/gpu_queue.sh OUT
#
# Jobs (issue: what it measures):
#   1-2  issue 53: 10 scripted Threading D0 source demos, then skill-mode generation at D2 at
#        the paper's gen_batch 2304 (attempts/s, success, the batch program's memory and the
#        card's peak; bench/gen_rates.py);
#   3-10 issue 53: the same for Coffee, Three Piece Assembly, Nut Assembly and Coffee
#        Preparation at batch 512 (their rates; each source job before its generation);
#   11-13 the budget's rows the GPU has not given yet (bench/budget.py --time: the residual-RL
#        chunk, the evaluation rollout, the generation batch), compiled for the GPU and timed;
#   14   issue 56: the residual-RL loop's environment steps/s at 1024 and 4096 environments
#        (bench/rl_throughput.py);
#   15-16 issue 55: unstable environments of random actions at 4096, Threading and Coffee
#        (bench/sim_throughput.py).
set -uo pipefail
out=${1:?usage: gpu_queue.sh OUT}
mkdir -p "$out"
here=$(dirname "$0")
. "$here/_gpu_env.sh"
gpu_check || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
deadline=$((SECONDS + ${QUEUE_S:-540}))
work=${WORK:-/tmp/gpu_queue}
mkdir -p "$work"
n=0
job() {  # NAME BOUND_S CMD...: run CMD under BOUND_S if the deadline leaves that much
  local name=$1 bound=$2
  shift 2
  n=$((n + 1))
  if ((n < ${FROM:-1})); then return; fi
  if ((SECONDS + bound > deadline)); then
    echo "[queue] $n $name skipped: ${bound} s do not fit the $((deadline - SECONDS)) s left"
    return
  fi
  local t0=$SECONDS
  timeout "$bound" "$@" >"$out/$name.log" 2>&1
  echo "[queue] $n $name rc=$? $((SECONDS - t0)) s"
}
src=$work/threading_D0.hdf5
job source 150 python3 -m rgen_jax.demos --task threading --num 10 --variant D0 --batch 16 \
  --no-cameras --seed 0 --overwrite --out "$src"
job gen_2304 380 python3 "$here/gen_rates.py" --task threading --mode skill --source "$src" \
  --batch 2304 --batches 1 --work "$work/gen" --out "$out/results.jsonl"
for t in coffee three_piece_assembly nut_assembly coffee_preparation; do
  job "source_$t" 150 python3 -m rgen_jax.demos --task "$t" --num 10 --variant D0 --batch 16 \
    --no-cameras --seed 0 --overwrite --out "$work/${t}_D0.hdf5"
  job "gen_$t" 300 python3 "$here/gen_rates.py" --task "$t" --mode skill \
    --source "$work/${t}_D0.hdf5" --batch 512 --batches 1 --work "$work/gen_$t" \
    --out "$out/results.jsonl"
done
budget="python3 $here/budget.py --jobs 1 --out $out/results.jsonl"
job budget_rl 420 $budget --time 2 --programs rl
job budget_eval 420 $budget --time 1 --programs eval
job budget_generate 300 $budget --time 1 --programs generate
job rl_throughput 300 python3 "$here/rl_throughput.py" --task threading --envs 1024 4096 \
  --batch 256 --updates 8 --chunks 3 --out "$out/results.jsonl"
for t in threading coffee; do
  job "sim_$t" 150 python3 "$here/sim_throughput.py" --task "$t" --batch 4096 --render off \
    --out "$out/results.jsonl"
done
tail -n 3 "$out"/*.log
