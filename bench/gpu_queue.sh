#!/usr/bin/env bash
# Every pending GPU measurement of the open issues, in priority order, each bounded in time, as
# one device call: JSON lines appended to OUT/results.jsonl (copy the new ones to docs/bench/),
# each job's log in OUT/<job>.log, the card in OUT/card.txt. A job starts only while the whole
# queue's deadline (QUEUE_S seconds, default 540: a 600 s device call) leaves it its own bound;
# FROM=N starts at job N (the next call of a queue that ran out of time).
#
#   bash bench/gpu_queue.sh OUT                  # everything pending, highest priority first
#   QUEUE_S=300 FROM=4 bash bench/gpu_queue.sh OUT
#
# Jobs (issue: what it measures):
#   1-4  issue 52: the budget's programs compiled for the GPU (XLA's figures there) and timed,
#        5 calls each (bench/budget.py --time): the step of Threading and Coffee, the
#        residual-RL chunk and the evaluation rollout, the BC update, the generation batch;
#   5    issue 56: the residual-RL loop's environment steps/s at 1024 and 4096 environments
#        (bench/rl_throughput.py), the figure the RL issue gates on;
#   6-7  issue 55: unstable environments of random actions at 4096, Threading and Coffee
#        (bench/sim_throughput.py).
set -uo pipefail
out=${1:?usage: gpu_queue.sh OUT}
mkdir -p "$out"
here=$(dirname "$0")
. "$here/_gpu_env.sh"
gpu_check || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
deadline=$((SECONDS + ${QUEUE_S:-540}))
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
budget="python3 $here/budget.py --jobs 1 --time 5 --out $out/results.jsonl --programs"
job budget_step 150 $budget step/threading step/coffee
job budget_rl_eval 240 $budget rl eval
job budget_bc 90 $budget bc/skill
job budget_generate 120 $budget generate
job rl_throughput 300 python3 "$here/rl_throughput.py" --task threading --envs 1024 4096 \
  --batch 256 --updates 8 --chunks 3 --out "$out/results.jsonl"
for t in threading coffee; do
  job "sim_$t" 150 python3 "$here/sim_throughput.py" --task "$t" --batch 4096 --render off \
    --out "$out/results.jsonl"
done
tail -n 3 "$out"/*.log
