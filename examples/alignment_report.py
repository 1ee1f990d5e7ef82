"""Score the offline aligners against the expert's true phases of a dataset made by `casil-collect`.

    .venv/bin/python examples/alignment_report.py --root outputs/quickstart/data/casil_fetch [--out results/alignment]

Writes <out>/alignment.json and <out>/alignment.md: per aligner, per-frame skill accuracy and mean absolute
boundary error (frames and % of episode length), over all episodes of the dataset.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from lerobot_casil.alignment import ALIGNERS, align_dataset, starts_to_labels
from lerobot_casil.collect import PHASES_FILENAME
from lerobot_casil.priors import DATASET_PRIORS_DIRNAME, load_task_priors


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--root", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("results/alignment"))
    args = p.parse_args()
    meta = LeRobotDatasetMetadata("local/report", root=args.root)
    tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
    priors = load_task_priors(args.root / DATASET_PRIORS_DIRNAME, list(tasks.values()))
    phases = json.loads((args.root / PHASES_FILENAME).read_text())
    rows = []
    for name in ALIGNERS:
        t0 = time.perf_counter()
        result = align_dataset(args.root, meta.features, tasks, priors, aligner=name, use_cache=False)
        seconds = time.perf_counter() - t0
        acc, err, err_pct = [], [], []
        for ep, starts in result.starts.items():
            true = np.array(phases[str(ep)])
            k = len(starts)
            acc.append(float((starts_to_labels(np.array(starts), len(true)) == true).mean()))
            true_starts = np.array([int(np.argmax(true == j)) for j in range(k)])
            e = np.abs(true_starts[1:] - np.array(starts[1:])).mean() if k > 1 else 0.0
            err.append(float(e))
            err_pct.append(100.0 * float(e) / len(true))
        rows.append(
            {
                "aligner": name,
                "episodes": len(acc),
                "frame_accuracy": float(np.mean(acc)),
                "boundary_error_frames": float(np.mean(err)),
                "boundary_error_pct": float(np.mean(err_pct)),
                "seconds": seconds,
            }
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "alignment.json").write_text(json.dumps({"dataset": str(args.root), "rows": rows}, indent=2))
    lines = [
        f"Alignment vs expert phases, dataset `{args.root}` (made by `examples/alignment_report.py`)",
        "",
        "| aligner | episodes | frame accuracy | boundary error (frames) | boundary error (% of episode) | time (s) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['aligner']} | {r['episodes']} | {100 * r['frame_accuracy']:.1f} % | {r['boundary_error_frames']:.2f} "
            f"| {r['boundary_error_pct']:.1f} % | {r['seconds']:.2f} |"
        )
    (args.out / "alignment.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
