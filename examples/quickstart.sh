#!/usr/bin/env bash
# The main job, end to end on a fresh machine, offline, on CPU (about 10 minutes on 2 cores):
#   1. set up .venv;  2. record expert demos of the casil_fetch task with casil-collect;
#   3. train CasIL with lerobot-train;  4. score it with lerobot-eval;  5. print the result.
# Knobs (environment variables): EPISODES (demos, default 50), STEPS (training steps, default 1500),
# EVAL_EPISODES (default 50), OUT_DIR (default outputs/quickstart; it is replaced on every run).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
OUT=${OUT_DIR:-outputs/quickstart}
EPISODES=${EPISODES:-50}
STEPS=${STEPS:-1500}
EVAL_EPISODES=${EVAL_EPISODES:-50}
rm -rf "$OUT"
mkdir -p "$OUT"
DATA="$OUT/data/casil_fetch"
CKPT="$OUT/train/casil/checkpoints/last/pretrained_model"

echo "== 1/3 collecting $EPISODES expert episodes into $DATA"
.venv/bin/casil-collect --env fetch --num-episodes "$EPISODES" --root "$DATA"

echo "== 2/3 training CasIL for $STEPS steps (log: $OUT/train.log)"
.venv/bin/lerobot-train --config_path=configs/policy/casil.json \
  --dataset.repo_id=local/casil_fetch --dataset.root="$DATA" \
  --output_dir="$OUT/train/casil" --steps="$STEPS" --save_freq="$STEPS" >"$OUT/train.log" 2>&1 \
  || { tail -n 40 "$OUT/train.log"; exit 1; }
grep -a "step:" "$OUT/train.log" | tr '\r' '\n' | grep -a "INFO" | sed 's/.*ot_train.py:[0-9]* //' | tail -n 3

echo "== 3/3 evaluating on $EVAL_EPISODES new episodes (log: $OUT/eval.log)"
.venv/bin/lerobot-eval --config_path=configs/env/casil_fetch.json --policy.path="$CKPT" \
  --eval.n_episodes="$EVAL_EPISODES" --output_dir="$OUT/eval/casil" >"$OUT/eval.log" 2>&1 \
  || { tail -n 40 "$OUT/eval.log"; exit 1; }

.venv/bin/python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
info = json.loads((out / "eval" / "casil" / "eval_info.json").read_text())["overall"]
print(f"CasIL on casil_fetch: success {info['pc_success']:.1f}% over {info['n_episodes']} episodes")
print(f"checkpoint: {out / 'train/casil/checkpoints/last/pretrained_model'}")
print(f"videos:     {out / 'eval/casil/videos'}")
PY
