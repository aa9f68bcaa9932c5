# Sourced by the bench scripts after their environment is set: stop at once, before minutes of
# device time go to a CPU run, when JAX does not come up on a GPU (an environment variable it
# refuses, a missing CUDA plugin). BENCH_ALLOW_CPU=1 skips the check (trying a script on a CPU).
if [[ ${BENCH_ALLOW_CPU:-0} != 1 ]]; then
  backend=$(python3 -c "import jax; print(jax.default_backend())" 2>&1 | tail -n 1)
  if [[ $backend != gpu ]]; then
    echo "error: JAX's backend is '$backend', not gpu (set BENCH_ALLOW_CPU=1 to run on a CPU)" >&2
    exit 1
  fi
fi
