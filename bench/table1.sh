#!/usr/bin/env bash
# Table 1 on one GPU: per task, the whole pipeline (train.py: source demos -> skill-mode
# generation -> behaviour cloning -> pose distillation -> skill RL -> termination fine-tuning ->
# skill RL again where Table 6 asks, then evaluate.py over the five variants; `python
# bench/table1_table.py runs/*/eval_EPISODESx1` prints the table), every task as its own
# job beside the others. Runs longer than a device call, so start it detached and poll:
#
#   setsid bash bench/table1.sh LOG_DIR EPISODES TASK[:KEY=VALUE,...] ... &
#   # LOG_DIR/<task>.log per task; LOG_DIR/done once every job has ended
#
# With E2E=1 each finished task also runs `train.py --steps distill_e2e` (Table 3) and the
# ablations (`python -m rgen_jax.experiments`; pose_noise on Nut Assembly's second stage).
# Each task's KEY=VALUE pairs are --set overrides for train.py (bc_steps=5000, the measured
# schedule, is set first; observations are the paper's images unless obs=state); source=PATH passes
# --source PATH (existing source demos instead of the scripted collection); after=TASK holds this
# task back until TASK's job has ended (two generation batches' peaks do not fit one 80 GB card
# together, and on an H200 Coffee's generation beside Threading's evaluation failed to allocate
# as well: Threading 54.2 then 67.9 GB, Coffee 11.0 GB). Runs land in runs/<task>;
# a rerun skips the steps whose artifacts exist. LOG_DIR/summary.jsonl gets one line per task:
# generation statistics, per-step wall times and the evaluation table.
set -uo pipefail
log=${1:?usage: table1.sh LOG_DIR EPISODES TASK[:K=V,...] ...}
episodes=${2:?usage: table1.sh LOG_DIR EPISODES TASK[:K=V,...] ...}
shift 2
mkdir -p "$log"
rm -f "$log/done"
. "$(dirname "$0")/_gpu_env.sh"
# No GPU: say so where table1_poll.sh looks (LOG_DIR/*.log) and end the poll at once.
if ! gpu_check >"$log/setup.log" 2>&1; then
  cat "$log/setup.log" >&2
  echo 1 >"$log/done"
  exit 1
fi
pids=()
for spec in "$@"; do
  task=${spec%%:*}
  sets=(--set bc_steps=5000)
  after=""
  if [[ $spec == *:* ]]; then
    IFS=, read -ra kv <<<"${spec#*:}"
    for item in "${kv[@]}"; do
      case $item in
        source=*) sets+=(--source "${item#source=}") ;;
        after=*) after=${item#after=} ;;
        *) sets+=(--set "$item") ;;
      esac
    done
  fi
  (
    if [[ -n $after ]]; then
      echo "[table1] $task waits for $after's job to end"
      until grep -qs "^\[table1\] $after rc=" "$log/$after.log"; do
        sleep 5
      done
    fi
    t0=$SECONDS
    python3 train.py --task "$task" --steps source,generate,train,distill,finetune,terms,refine \
      "${sets[@]}" &&
      t1=$SECONDS &&
      python3 evaluate.py --run "runs/$task" --episodes "$episodes" --seeds 1 \
        --out "runs/$task/eval_${episodes}x1"
    rc=$?
    # With E2E=1: Table 3 (end-to-end distillation) and the ablations on the finished run.
    if [[ $rc == 0 && ${E2E:-0} == 1 ]]; then
      python3 train.py --task "$task" --steps distill_e2e "${sets[@]}" || rc=$?
      for exp in skill_gain distill_iterations learned_term replan; do
        python3 -m rgen_jax.experiments "$exp" --run "runs/$task" || rc=$?
      done
      if [[ $task == nut_assembly ]]; then
        python3 -m rgen_jax.experiments pose_noise --run "runs/$task" --stage 1 || rc=$?
      fi
    fi
    echo "[table1] $task rc=$rc train_s=$((${t1:-$SECONDS} - t0)) total_s=$((SECONDS - t0))"
    python3 bench/table1_summary.py "runs/$task" "runs/$task/eval_${episodes}x1" \
      --log "$log/$task.log" \
      >>"$log/summary.jsonl" || true
    exit $rc
  ) >"$log/$task.log" 2>&1 &
  pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
echo "$status" >"$log/done"
exit $status
