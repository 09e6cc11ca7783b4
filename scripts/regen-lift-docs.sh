#!/usr/bin/env bash
# Every table in docs/ that the shipped lifting networks (weights/panda/lift.*, angles.*)
# move, written again by its own command (the one its header names), in order. Run it after
# replacing those weights. About 4-5 hours on this project's 2-core machines, so it resumes:
# each finished step is listed in runs/regen-lift-docs.done and skipped the next time; a step
# cut off runs again from its start (experiments lift keeps the rows it measured with these
# weights: its row cache is cleared only when the step first starts).
#
#   scripts/regen-lift-docs.sh            # all steps not done yet
#   scripts/regen-lift-docs.sh --list     # the steps and which are done
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
R=${ROBOKEYGEN:-target/release/robokeygen}
done_file=runs/regen-lift-docs.done
mkdir -p runs
touch "$done_file"

steps=(targets unseen lift stages stages-gate stages-online estimate real backends)

run_step() {
  case "$1" in
    targets) "$R" experiments targets --out docs/results.md ;;
    unseen) "$R" experiments targets --cameras fhd81,xbox62,rs70,azure93 --seed-base 9000 --work-dir runs/experiments-unseen --skip-bench --out docs/results-unseen.md ;;
    lift)
      if ! grep -qx "lift-started" "$done_file"; then
        rm -f runs/experiments-lift/*.row.json
        echo lift-started >> "$done_file"
      fi
      "$R" experiments lift --resume ;;
    stages) "$R" experiments stages --cameras xbox62,rs70,azure93 ;;
    stages-gate) "$R" experiments stages --cameras xbox62,rs70,azure93 --only 'default (' --only 'the default before' --only 'sweeps above 2 x the batch' --only "estimate's default" --repeats 3 --out docs/results-stages-gate.md ;;
    stages-online) "$R" experiments stages --only 'tracked within 3 px' --repeats 5 --out docs/results-stages-online.md ;;
    estimate) "$R" experiments estimate --scene frame --frames 1000 --work-dir runs/det1000 --gpu-seqs 1 ;;
    real) "$R" experiments real ;;
    backends) "$R" experiments backends --frames 400 --out docs/results-gpu.md ;;
  esac
}

if [ "${1:-}" = "--list" ]; then
  for s in "${steps[@]}"; do
    if grep -qx "$s" "$done_file"; then echo "done  $s"; else echo "to do $s"; fi
  done
  exit 0
fi
for s in "${steps[@]}"; do
  if grep -qx "$s" "$done_file"; then
    continue
  fi
  echo "regen-lift-docs: $s ($(date -u +%H:%M))"
  start=$(date +%s)
  run_step "$s"
  echo "$s" >> "$done_file"
  echo "regen-lift-docs: $s done in $(( $(date +%s) - start )) s"
done
echo "regen-lift-docs: every step done; remove $done_file before the next set of weights"
