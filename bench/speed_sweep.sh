#!/usr/bin/env bash
# Task-scene physics speed: where a Threading substep spends its time on the GPU under the
# default and cheaper solver settings (bench/step_profile.py), and the Coffee skill-mode
# generation rate (bench/gen_rates.py). Parallel jobs; timed sections under OUT_DIR/gpu.lock.
#
#   bash bench/speed_sweep.sh SRC_DIR OUT_DIR [BATCH]
#
# Appends JSON lines to OUT_DIR/results.jsonl; logs in OUT_DIR/*.log.
set -uo pipefail
src=${1:?usage: speed_sweep.sh SRC_DIR OUT_DIR [BATCH]}
out=${2:?usage: speed_sweep.sh SRC_DIR OUT_DIR [BATCH]}
batch=${3:-4096}
mkdir -p "$out"
source "$(dirname "$0")/_jobs.sh"
prof="python3 bench/step_profile.py --task threading --batch $batch"
run p_default $prof
run p_ls4 $prof --ls-iterations 4
run p_it5 $prof --iterations 5
run p_b1024 python3 bench/step_profile.py --task threading --batch 1024
XLA_FLAGS=--xla_gpu_triton_gemm_any=true run p_triton $prof
run gen_coffee_skill python3 bench/gen_rates.py --task coffee --mode skill \
  --source "$src/coffee_D0.hdf5" --batch 512 --batches 1
wait_all
