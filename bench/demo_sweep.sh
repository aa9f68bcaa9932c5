#!/usr/bin/env bash
# Scripted-demo success of Threading and Coffee at D0 and D2 on one GPU, plus the physics settings
# whose effect on those rates the issue asks for (Coffee's impratio, 4 solver iterations).
#
#   bash bench/demo_sweep.sh OUT_DIR [EPISODES]
#
# Runs the jobs as parallel processes (compilation is CPU-bound, the rollouts are small), each
# with a slice of GPU memory, and appends one JSON line per (task, variant, setting) to
# OUT_DIR/demo_success.jsonl. Wall times of parallel jobs are not throughput figures.
set -euo pipefail
out=${1:?usage: demo_sweep.sh OUT_DIR [EPISODES]}
n=${2:-512}
mkdir -p "$out"
export XLA_CLIENT_MEM_FRACTION=0.12
log="$out/demo_success.jsonl"
trap 'rm -f tasks/*/.sweep_*.xml' EXIT

# A scene variant is the task's MJCF with its <option .../> line replaced; it is written beside
# the real one because the scenes include ../common/*.xml.
variant_scene() {  # task tag option-line
  python3 - "$@" <<'EOF'
import pathlib, re, sys
task, tag, option = sys.argv[1:]
src = pathlib.Path("tasks", task, "scene.xml")
text, n = re.subn(r"<option [^>]*/>", option, src.read_text(), count=1)
assert n == 1, f"{src} has no <option .../> line"
dst = src.with_name(f".sweep_{tag}.xml")
dst.write_text(text)
print(dst)
EOF
}

pids=()
job() {  # name, demo_success args...
  local name=$1; shift
  python3 bench/demo_success.py --episodes "$n" --out "$log" "$@" >"$out/$name.log" 2>&1 &
  pids+=($!)
}
job threading --task threading --variant D0 D2 --tag default
job threading_it4 --task threading --variant D2 --iterations 4 --tag iterations_4
job coffee --task coffee --variant D0 D2 --tag default
job coffee_imp20 --task coffee --variant D2 --tag impratio_20 \
  --scene "$(variant_scene coffee imp20 '<option iterations="10" impratio="20"/>')"
job coffee_it4 --task coffee --variant D2 --iterations 4 --tag iterations_4
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
exit $status
