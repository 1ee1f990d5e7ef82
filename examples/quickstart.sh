#!/usr/bin/env bash
# The main job, end to end on a fresh machine, offline, on CPU (about 15 minutes on 2 cores after setup):
#   1. set up .venv;  2. record 50 expert demos of the casil_fetch task with casil-collect;
#   3. train CasIL and flat BC on them with lerobot-train (1500 steps each, batch 32);
#   4. score both with lerobot-eval on the same 50 new episodes;  5. print the comparison, plots and videos.
# It is benchmarks/benchmark.py's quick preset at 50 demos; `--preset quick` alone adds 20 demos, and
# `--preset full` runs the paper-style grid (see the README). Extra arguments go to benchmarks/benchmark.py,
# e.g. `bash examples/quickstart.sh --envs kitchen --steps 3000`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
OUT=${OUT_DIR:-outputs/quickstart}
rm -rf "$OUT"
.venv/bin/python benchmarks/benchmark.py --preset quick --demos 50 --keep-checkpoints \
  --work "$OUT" --out "$OUT/results" "$@"
echo "table: $OUT/results/results.md   plot: $OUT/results/success_vs_demos.png"
echo "videos: $OUT/evals/<cell>/videos/   checkpoints: $OUT/runs/<cell>/checkpoints/last/pretrained_model"
