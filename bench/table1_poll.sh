#!/usr/bin/env bash
# Poll a detached bench/table1.sh run from a device call: wait until LOG_DIR/done or SECONDS
# have passed, print the tail of every task's log and nvidia-smi's memory line, and pack the
# logs, summaries and evaluation tables into OUT/table1.tgz (one file comes back).
#
#   bash bench/table1_poll.sh LOG_DIR SECONDS OUT
set -uo pipefail
log=${1:?usage: table1_poll.sh LOG_DIR SECONDS OUT}
secs=${2:?usage: table1_poll.sh LOG_DIR SECONDS OUT}
out=${3:?usage: table1_poll.sh LOG_DIR SECONDS OUT}
end=$((SECONDS + secs))
while [[ ! -f $log/done && $SECONDS -lt $end ]]; do sleep 5; done
nvidia-smi --query-gpu=name,memory.used,memory.total,utilization.gpu --format=csv,noheader || true
for f in "$log"/*.log; do
  [[ -f $f ]] || continue
  echo "== $f"
  tail -c 1500 "$f" | tr '\r' '\n' | tail -n 12
done
[[ -f $log/done ]] && echo "DONE status=$(cat "$log/done")"
mkdir -p "$out"
files=("$log")
for d in runs/*/; do
  files+=("$d"config.json "$d"generated.stats.json "$d"models/history.json "$d"eval_*/results.* "$d"models/*.png)
done
tar czf "$out/table1.tgz" --ignore-failed-read "${files[@]}" 2>/dev/null || true
