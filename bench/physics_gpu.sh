#!/usr/bin/env bash
# Issue 33's GPU figures: physics settings of the task scenes against their current settings,
# measured in the same call. SETTINGS is a list of TAG=FLAGS (FLAGS: the overrides that
# bench/sim_throughput.py and bench/demo_success.py share, commas for spaces), "base=" being the
# scenes as they are. Per task and setting:
#   - control steps/s at batch BATCHES (4096) without cameras (RENDER=both adds them);
#   - the scripted demonstrator's success at D2 over DEMO_EPISODES (512) episodes.
# MAX_JOBS (2) jobs compile side by side and take turns on the card while timed (_jobs.sh), each
# bounded by STEP_TIMEOUT seconds. Results: OUT/results.jsonl, each row tagged.
#
#   SETTINGS="base= cap24=--numeric,max_contact_points=24 it5=--iterations,5,--ls-iterations,4" \
#     TASKS="threading coffee" STEP_TIMEOUT=540 bash bench/physics_gpu.sh OUT
set -uo pipefail
out=${1:?usage: physics_gpu.sh OUT}
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$out/card.txt"
. "$(dirname "$0")/_jobs.sh"
export MAX_JOBS=${MAX_JOBS:-2}
for t in ${TASKS:-threading coffee}; do
  for item in ${SETTINGS:-base=}; do
    tag=${item%%=*}
    IFS=, read -r -a flags <<<"${item#*=}"
    run "sim_${t}_$tag" python3 bench/sim_throughput.py --task "$t" "${flags[@]}" --tag "$tag" \
      --batch ${BATCHES:-4096} --render "${RENDER:-off}"
    run "demo_${t}_$tag" python3 bench/demo_success.py --task "$t" "${flags[@]}" --tag "$tag" \
      --variant D2 --episodes "${DEMO_EPISODES:-512}"
  done
done
wait_all
status=$?
cat "$out/results.jsonl" 2>/dev/null
exit $status
