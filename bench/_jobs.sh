# Shared by the bench/*_sweep.sh scripts: parallel GPU jobs that compile together and take turns
# on the card (each script's timed section holds $out/gpu.lock). Source it after setting `out`.
#   run NAME CMD...   start CMD in the background, logging to $out/NAME.log
#   wait_all          wait for every job; returns 1 if any failed
# Jobs share the card, so none preallocates; without preallocation JAX's allocator stops at 75 % of
# the card unless a fraction is set (a Threading skill-mode batch of 2304 ran out there on an H100).
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
# The current name only: this JAX refuses XLA_PYTHON_CLIENT_MEM_FRACTION beside it (and falls
# back to the CPU), so a fraction given under the old name is moved over.
export XLA_CLIENT_MEM_FRACTION=${XLA_CLIENT_MEM_FRACTION:-${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.95}}
unset XLA_PYTHON_CLIENT_MEM_FRACTION
. "$(dirname "${BASH_SOURCE[0]}")/_gpu_check.sh"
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
