# Shared by the bench/*_sweep.sh scripts: parallel GPU jobs that compile together and take turns
# on the card (each script's timed section holds $out/gpu.lock). Source it after setting `out`.
#   run NAME CMD...   start CMD in the background, logging to $out/NAME.log
#   wait_all          wait for every job; returns 1 if any failed
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
pids=()
run() {
  local name=$1; shift
  timeout "${STEP_TIMEOUT:-560}" "$@" --lock "$out/gpu.lock" --out "$out/results.jsonl" \
    >"$out/$name.log" 2>&1 &
  pids+=($!)
}
wait_all() {
  local status=0
  for pid in "${pids[@]}"; do wait "$pid" || status=1; done
  return $status
}
