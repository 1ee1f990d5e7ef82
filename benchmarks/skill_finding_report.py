"""Skill finding on the task suite: every task (tuning and test) x aligner x number of demos.

    .venv/bin/python benchmarks/skill_finding_report.py [--tasks ...] [--aligners hierarchical_hmm controller_em
        hmm uniform] [--demos 20 50 100] [--work data/skill_suite] [--out results/skill_finding]
        [--cost-lengths 250 500 1000 2000 5000]

Builds each task of `lerobot_casil.bench.skill_suite.SUITE` once (100 expert demos, seed 0) into <work>/<task>
as a LeRobotDataset with its prior file and true-phase file, then aligns its first 20 / 50 / 100 episodes with
each aligner through `align_dataset` (the code `casil-annotate` and `lerobot-train` run; cache off) and scores
per-frame accuracy and the mean absolute boundary error (% of the episode) against the true phases. The
tuning/test split is `benchmarks/skill_suite_split.json`. For the default aligner at the largest size it also
runs `casil-annotate` itself and scores the LeRobot `subtask` rows it wrote, so the figure users get is the one
measured. Cells are cached in <out>/cells.json: an interrupted run resumes where it stopped.

Cost: seconds per episode of the default aligner on synthetic episodes of T frames (K = 4), which should grow
linearly in T x K (`--cost-lengths` with no values skips it).

Writes <out>/skill_finding.json, <out>/skill_finding.md and <out>/alignment_cost.png.
"""

import argparse
import json
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from lerobot_casil.alignment import DEFAULT_ALIGNER, align_dataset, starts_to_labels
from lerobot_casil.alignment.scoring import read_expert_phases, true_starts
from lerobot_casil.alignment.subtasks import read_subtask_rows
from lerobot_casil.bench.alignment_cost import cost
from lerobot_casil.bench.collect import reuse_or_build
from lerobot_casil.bench.skill_suite import SUITE, build_task
from lerobot_casil.priors import DATASET_PRIORS_DIRNAME, load_task_priors

SPLIT_PATH = Path(__file__).with_name("skill_suite_split.json")
GOAL_ACCURACY, GOAL_ERROR_PCT = 95.0, 3.0


def task_dataset(name: str, work: Path, episodes: int) -> Path:
    return reuse_or_build(work / name, episodes, lambda: build_task(name, work / name, episodes), name)


def score_starts(starts: dict[int, list[int]], phases: dict) -> tuple[float, float]:
    """Mean per-frame accuracy (%) and boundary error (% of the episode) over the episodes of `starts`."""
    acc, err = [], []
    for ep, s in starts.items():
        true = np.asarray(phases[str(ep)])
        k = int(true.max()) + 1
        acc.append(float((starts_to_labels(np.asarray(s), len(true)) == true).mean()))
        err.append(100 * float(np.abs(true_starts(true, k)[1:] - np.asarray(s)[1:]).mean()) / len(true))
    return 100 * float(np.mean(acc)), float(np.mean(err))


def align_cell(root: Path, aligner: str, n: int) -> dict:
    meta = LeRobotDatasetMetadata("local/report", root=root)
    tasks = {int(i): t for i, t in zip(meta.tasks["task_index"], meta.tasks.index, strict=True)}
    priors = load_task_priors(root / DATASET_PRIORS_DIRNAME, list(tasks.values()))
    t0 = time.perf_counter()
    result = align_dataset(root, meta.features, tasks, priors, aligner, use_cache=False, episodes=list(range(n)))
    seconds = time.perf_counter() - t0
    acc, err = score_starts(result.starts, read_expert_phases(root))
    return {"accuracy": acc, "boundary_error_pct": err, "seconds_per_episode": seconds / n}


def annotate_cell(root: Path, work_copy: Path) -> dict:
    """casil-annotate with the default aligner on a copy of the dataset, scored from the subtask rows it wrote."""
    from lerobot_casil.cli.annotate import main as annotate_main

    if work_copy.exists():
        shutil.rmtree(work_copy)
    shutil.copytree(root, work_copy)
    t0 = time.perf_counter()
    annotate_main(["--root", str(work_copy), "--text-encoder", "hashing", "--report-dir", str(work_copy / "report")])
    seconds = time.perf_counter() - t0
    meta = LeRobotDatasetMetadata("local/report", root=work_copy)
    rows = read_subtask_rows(work_copy, meta.features)
    phases = read_expert_phases(work_copy)
    fps = meta.fps
    starts = {ep: [int(round(ts * fps)) for ts, _ in sorted(r)] for ep, r in rows.items()}
    acc, err = score_starts(starts, phases)
    shutil.rmtree(work_copy)
    return {"accuracy": acc, "boundary_error_pct": err, "seconds_per_episode": seconds / len(starts)}


def markdown(cells: dict, split: dict, aligners: list[str], demos: list[int], costs: list, argv: str) -> str:
    lines = [
        "# Skill finding on the task suite",
        "",
        f"Made by `{argv}` on {platform.node()} ({platform.processor() or platform.machine()}), offline.",
        "Each cell: per-frame accuracy / mean boundary error (% of the episode) against the expert's true phases,",
        "then seconds per episode. Goal: >= 95 % and <= 3 % on the **test** tasks, with no per-task settings.",
        "",
    ]
    for part in ("tuning", "test"):
        lines += [f"## {part.capitalize()} tasks", ""]
        head = "| task | state recorded | what differs between skills | demos | " + " | ".join(f"`{a}`" for a in aligners)
        lines += [head + " |", "|---" * (4 + len(aligners)) + "|"]
        for task in split[part]:
            spec = SUITE[task]
            for n in demos:
                row = [task, "robot only" if spec.robot_state_only else "robot + objects", spec.what_differs, str(n)]
                for a in aligners:
                    c = cells.get(f"{task}|{a}|{n}")
                    row.append("" if c is None else f"{c['accuracy']:.1f} % / {c['boundary_error_pct']:.2f} % "
                               f"({c['seconds_per_episode']:.3f} s)")
                lines.append("| " + " | ".join(row) + " |")
        lines += ["", f"Mean over the {part} tasks:", "", "| aligner | " + " | ".join(f"{n} demos" for n in demos)
                  + " |", "|---" * (1 + len(demos)) + "|"]
        for a in aligners:
            row = [f"`{a}`"]
            for n in demos:
                got = [cells[k] for k in (f"{t}|{a}|{n}" for t in split[part]) if k in cells]
                if len(got) < len(split[part]):
                    row.append("incomplete")
                    continue
                acc = np.mean([c["accuracy"] for c in got])
                err = np.mean([c["boundary_error_pct"] for c in got])
                row.append(f"{acc:.1f} % / {err:.2f} %")
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
        fails = [
            f"{t} ({n} demos: {c['accuracy']:.1f} % / {c['boundary_error_pct']:.2f} %)"
            for t in split[part]
            for n in demos
            if (c := cells.get(f"{t}|{DEFAULT_ALIGNER}|{n}"))
            and (c["accuracy"] < GOAL_ACCURACY or c["boundary_error_pct"] > GOAL_ERROR_PCT)
        ]
        lines += [f"Cells where the default (`{DEFAULT_ALIGNER}`) misses the goal: " + ("; ".join(fails) or "none"), ""]
    annotated = {k: c for k, c in cells.items() if k.endswith("|casil-annotate")}
    if annotated:
        lines += ["## Through `casil-annotate` (default aligner, all demos, scored from the `subtask` rows written)",
                  "", "| task | accuracy | boundary error | seconds per episode |", "|---|---|---|---|"]
        for k, c in annotated.items():
            lines.append(f"| {k.split('|')[0]} | {c['accuracy']:.1f} % | {c['boundary_error_pct']:.2f} % | "
                         f"{c['seconds_per_episode']:.3f} |")
        lines.append("")
    if costs:
        lines += ["## Cost against episode length (default aligner, K = 4, 10 synthetic episodes)", "",
                  "| T | seconds per episode | microseconds per frame x skill |", "|---|---|---|"]
        lines += [f"| {c['T']} | {c['seconds_per_episode']:.3f} | {c['us_per_frame_skill']:.2f} |" for c in costs]
        lines += ["", "![cost](alignment_cost.png)", ""]
    return "\n".join(lines)


def plot_cost(costs: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    t = [c["T"] for c in costs]
    ax.plot(t, [c["seconds_per_episode"] for c in costs], "o-", label=f"{DEFAULT_ALIGNER}")
    slope = costs[-1]["seconds_per_episode"] / costs[-1]["T"]
    ax.plot(t, [slope * x for x in t], "--", color="grey", label="linear in T (through the last point)")
    ax.set_xlabel("frames per episode T (K = 4)")
    ax.set_ylabel("seconds per episode")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    split = json.loads(SPLIT_PATH.read_text())
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=split["tuning"] + split["test"], choices=sorted(SUITE))
    p.add_argument("--aligners", nargs="+", default=[DEFAULT_ALIGNER, "controller_em", "hmm", "uniform"])
    p.add_argument("--demos", nargs="+", type=int, default=[20, 50, 100])
    p.add_argument("--work", type=Path, default=Path("data/skill_suite"))
    p.add_argument("--out", type=Path, default=Path("results/skill_finding"))
    p.add_argument("--cost-lengths", nargs="*", type=int, default=[250, 500, 1000, 2000, 5000])
    p.add_argument("--no-annotate", action="store_true", help="skip the casil-annotate cells")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    cache = args.out / "cells.json"
    cells = json.loads(cache.read_text()) if cache.exists() else {}
    for task in args.tasks:
        root = task_dataset(task, args.work, max(args.demos))
        for aligner in args.aligners:
            for n in args.demos:
                key = f"{task}|{aligner}|{n}"
                if key in cells:
                    continue
                cells[key] = align_cell(root, aligner, n)
                c = cells[key]
                print(f"[skill_finding] {key}: {c['accuracy']:.1f} % / {c['boundary_error_pct']:.2f} % "
                      f"({c['seconds_per_episode']:.3f} s/episode)", flush=True)
                cache.write_text(json.dumps(cells, indent=1))
        key = f"{task}|casil-annotate"
        if not args.no_annotate and key not in cells:
            cells[key] = annotate_cell(root, args.work / f".{task}_annotate")
            cache.write_text(json.dumps(cells, indent=1))
    costs = cost(args.cost_lengths) if args.cost_lengths else []
    if costs:
        plot_cost(costs, args.out / "alignment_cost.png")
    argv = " ".join([".venv/bin/python benchmarks/skill_finding_report.py", *sys.argv[1:]])
    (args.out / "skill_finding.json").write_text(json.dumps({"cells": cells, "cost": costs, "split": split,
                                                              "command": argv}, indent=1))
    (args.out / "skill_finding.md").write_text(markdown(cells, split, args.aligners, args.demos, costs, argv))
    print(f"[skill_finding] wrote {args.out / 'skill_finding.md'}")


if __name__ == "__main__":
    main()
