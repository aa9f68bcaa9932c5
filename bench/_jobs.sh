# Shared by the bench/*_sweep.sh scripts: parallel GPU jobs that compile together and take turns
# on the card (each script's timed section holds $out/gpu.lock). Source it after setting `out`.
#   run NAME CMD...   start CMD in the background, logging to $out/NAME.log; with MAX_JOBS set,
#                     first wait until fewer than MAX_JOBS of them run (compiles share the CPU)
#   wait_all          wait for every job; returns 1 if any failed
. "$(dirname "${BASH_SOURCE[0]}")/_gpu_env.sh"
gpu_check || exit 1
pids=()
run() {
  local name=$1; shift
  if [[ -n ${MAX_JOBS:-} ]]; then
    while (($(jobs -rp | wc -l) >= MAX_JOBS)); do wait -n; done
  fi
  timeout "${STEP_TIMEOUT:-560}" "$@" --lock "$out/gpu.lock" --out "$out/results.jsonl" \
    >"$out/$name.log" 2>&1 &
  pids+=($!)
}
wait_all() {
  local status=0
  for pid in "${pids[@]}"; do wait "$pid" || status=1; done
  return $status
}
