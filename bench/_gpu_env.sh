# Sourced by every GPU bench script: the environment of jobs that share one card, and
# `gpu_check`, which fails (saying why) when JAX does not come up on a GPU, before minutes of
# device time go to a CPU run (an environment variable JAX refuses, a missing CUDA plugin).
# BENCH_ALLOW_CPU=1 makes it pass (trying a script on a CPU).
#
# Jobs share the card, so none preallocates; without preallocation JAX's allocator stops at 75 % of
# the card unless a fraction is set (a Threading skill-mode batch of 2304 ran out there on an H100).
# The current name only: this JAX refuses XLA_PYTHON_CLIENT_MEM_FRACTION beside it (and falls
# back to the CPU), so a fraction given under the old name is moved over.
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
export XLA_CLIENT_MEM_FRACTION=${XLA_CLIENT_MEM_FRACTION:-${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.95}}
unset XLA_PYTHON_CLIENT_MEM_FRACTION

gpu_check() {
  [[ ${BENCH_ALLOW_CPU:-0} == 1 ]] && return 0
  local backend
  backend=$(python3 -c "import jax; print(jax.default_backend())" 2>&1 | tail -n 1)
  if [[ $backend != gpu ]]; then
    echo "error: JAX's backend is '$backend', not gpu (set BENCH_ALLOW_CPU=1 to run on a CPU)" >&2
    return 1
  fi
}
