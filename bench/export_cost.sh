#!/usr/bin/env bash
# LeRobot export cost of a demo file: every demo as tables only (no video), then the first N
# demos with each camera of the task rendered from the states and encoded. One JSON line each
# (the export's summary: episodes, frames, bytes, wall_s), on stdout.
#
#   bash bench/export_cost.sh G.hdf5 OUTDIR [N=20]
set -euo pipefail
data=${1:?usage: export_cost.sh G.hdf5 OUTDIR [N]}
out=${2:?usage: export_cost.sh G.hdf5 OUTDIR [N]}
n=${3:-20}
mkdir -p "$out"
python -m rgen_jax.export lerobot --dataset "$data" --out "$out/tables" --cameras none --overwrite \
  2>>"$out/log.txt"
python -m rgen_jax.export lerobot --dataset "$data" --out "$out/video_$n" --episodes "$n" \
  --overwrite 2>>"$out/log.txt"
