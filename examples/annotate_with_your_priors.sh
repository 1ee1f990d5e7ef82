#!/usr/bin/env bash
# Find the skills in a dataset with a prior file written in your own words, and look at what the aligner found.
#   bash examples/annotate_with_your_priors.sh [DATASET]     (default: 10 Fetch expert demos, recorded first)
# casil-annotate writes one LeRobot `subtask` row per skill into the dataset (all-or-nothing) and a report;
# train on exactly those labels with `lerobot-train ... --policy.aligner=annotations`.
set -euo pipefail
cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
BIN=.venv/bin
ROOT=${1:-outputs/examples/fetch_10}
OUT=outputs/examples
mkdir -p "$OUT"
[ -f "$ROOT/meta/info.json" ] || "$BIN/casil-collect" --env fetch --num-episodes 10 --root "$ROOT"

# One skill per line, in the order a person would do them; the header names the dataset's task string.
cat > "$OUT/my_priors.txt" <<'PRIORS'
# task: Pick up the block and place it at the target.
Reach over the block.
Go down and close the gripper on it.
Bring it to the goal.
Keep it still at the goal.
PRIORS

"$BIN/casil-annotate" --root "$ROOT" --priors "$OUT/my_priors.txt" --text-encoder hashing \
  --report-dir "$OUT/annotate_report"
cat "$OUT/annotate_report/boundaries.md"
echo "plots: $OUT/annotate_report/timelines.png $OUT/annotate_report/scores.png"
