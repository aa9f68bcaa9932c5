#!/usr/bin/env bash
# Generation success rates of both modes for Threading and Coffee at D2, as four parallel
# processes on one GPU (each with a slice of its memory), from given source files.
#
#   bash bench/datagen_rates.sh SRC_DIR OUT_DIR [NUM] [BATCH] [MAX_ATTEMPTS]
#
# SRC_DIR holds <task>_D0.hdf5 (python -m rgen_jax.demos.collect --no-cameras ...). Each run
# writes OUT_DIR/<task>_<mode>.stats.json (also when it stops short of NUM: "complete": false)
# and a log. The processes share the GPU, so their wall times are not throughput figures.
set -uo pipefail
src=${1:?usage: datagen_rates.sh SRC_DIR OUT_DIR [NUM] [BATCH] [MAX_ATTEMPTS]}
out=${2:?usage: datagen_rates.sh SRC_DIR OUT_DIR [NUM] [BATCH] [MAX_ATTEMPTS]}
num=${3:-300}
batch=${4:-512}
max_attempts=${5:-2048}
work=${WORK:-/tmp/rgen_rates}
mkdir -p "$out" "$work"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-0.22}
pids=()
for task in threading coffee; do
  for mode in mimicgen skill; do
    timeout "${STEP_TIMEOUT:-480}" python3 -m rgen_jax.datagen --task "$task" \
      --source "$src/${task}_D0.hdf5" --num "$num" --variant D2 --mode "$mode" --batch "$batch" \
      --max-attempts "$max_attempts" --out "$work/${task}_${mode}.hdf5" --overwrite --no-resume \
      >"$out/${task}_${mode}.log" 2>&1 &
    pids+=($!)
  done
done
for pid in "${pids[@]}"; do wait "$pid"; done
cp "$work"/*.stats.json "$out"/ 2>/dev/null
# Runs stopped by the timeout: sum the statistics of their finished batches.
python3 - "$work" "$out" <<'PY'
import json, pathlib, sys
from rgen_jax.datagen.__main__ import _read_part
work, out = map(pathlib.Path, sys.argv[1:])
for parts in sorted(work.glob("*.hdf5.parts")):
    name = parts.name.removesuffix(".hdf5.parts")
    if (out / f"{name}.stats.json").exists():
        continue
    rows = [_read_part(p)[1]["batch_stats"] for p in sorted(parts.glob("batch_*.hdf5"))]
    tot = {k: sum(r[k] for r in rows) for k in ("attempts", "successes", "unstable", "kept", "wall_s")}
    tot["stage_hits"] = [sum(x) for x in zip(*(r["stage_hits"] for r in rows))] if rows else []
    tot["plan_hits"] = [sum(x) for x in zip(*(r["plan_hits"] for r in rows))] if rows else []
    tot["batches"] = len(rows)
    (out / f"{name}.stats.json").write_text(json.dumps({"complete": False, "timed_out": True, **tot}))
PY
ls "$out"
