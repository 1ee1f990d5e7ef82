"""Datasets like the ones LeRobot users record: a camera stored as MP4 video plus the robot's own state, no object
state. How fast their frames are read, and how well the skills are found in them.

    .venv/bin/python benchmarks/video_data_report.py --envs fetch kitchen --demos 20
    .venv/bin/python benchmarks/video_data_report.py --clip-model DIR     # also the 'clip' aligner, DIR a CLIP folder

For every env it collects (once, reused later) `--demos` expert demos with `casil-collect --images --videos
--robot-state-only` (96x96 camera, seed 0) under `--work`, then measures:

1. **Reading the camera**: every frame through `LeRobotDataset[i]` (what a per-sample reader does; each call
   seeks back to a keyframe and decodes forward) against `lerobot_casil.camera_frames.episode_frames` (every
   episode decoded once, front to back, through LeRobot's own decoder; what the history windows and the clip
   aligner use); frames per second of each, checked equal frame by frame; the uint8 frame store's size.
2. **Skill finding** against the expert's true phases (the separate phase file): the default aligner
   (`hierarchical_hmm`, which reads the robot's state and actions, not the camera) and, with `--clip-model`,
   the 'clip' aligner on the video frames. The tests' tiny CLIP (`tests/support/tiny_clip.py`, trained on
   coloured squares) makes the clip row plumbing only: it shows the video path runs, not what CLIP finds.

Writes <out>/video_data.json and <out>/video_data.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def log(msg: str) -> None:
    print(f"[video_data_report] {time.strftime('%H:%M:%S')} {msg}", flush=True)


def dataset(env: str, demos: int, work: Path) -> Path:
    from lerobot_casil.bench.collect import collect, reuse_or_build

    root = work / f"{env}_video_robot_state_{demos}"
    return reuse_or_build(root, demos, lambda: collect(env, demos, root, f"local/casil_{env}", seed=0, images=True,
                                                       videos=True, robot_state_only=True, progress=False),
                          f"{env} (video + robot state)")


def reading(root: Path, camera: str = "observation.image", per_sample_frames: int = 300) -> dict:
    """Frames per second of the two ways of reading the camera, and whether they agree."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    from lerobot_casil.camera_frames import episode_frames

    meta = LeRobotDatasetMetadata("local/video", root=root)
    t0 = time.perf_counter()
    frames = {}
    for _, index, episode in episode_frames(meta, camera):
        for row, i in enumerate(index):
            frames[int(i)] = episode[row]
    once_s = time.perf_counter() - t0
    ds = LeRobotDataset("local/video", root=root)
    sample = list(range(min(per_sample_frames, len(ds))))
    t0 = time.perf_counter()
    per_sample = [(ds[i][camera] * 255).round().to(torch.uint8) for i in sample]
    per_sample_s = time.perf_counter() - t0
    equal = all(torch.equal(per_sample[j], frames[i]) for j, i in enumerate(sample))
    shape = tuple(next(iter(frames.values())).shape)
    return {
        "frames": len(frames),
        "episodes": meta.total_episodes,
        "decoded_once_frames_per_s": len(frames) / once_s,
        "per_sample_frames_per_s": len(sample) / per_sample_s,
        "speedup": (len(frames) / once_s) / (len(sample) / per_sample_s),
        "equal_to_lerobot_dataset": bool(equal),
        "frame_store_mb": len(frames) * int(np.prod(shape)) / 1e6,
        "video_mb": sum(p.stat().st_size for p in (root / "videos").rglob("*.mp4")) / 1e6,
    }


def skill_finding(root: Path, aligner: str, clip_model: str | None) -> dict:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_casil.alignment import align_dataset
    from lerobot_casil.alignment.scoring import boundary_statistics, read_expert_phases
    from lerobot_casil.priors import load_task_priors

    meta = LeRobotDatasetMetadata("local/video", root=root)
    tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
    priors = load_task_priors(root / "cognition_priors", list(tasks.values()))
    kwargs = {"alignment_model": clip_model} if aligner == "clip" else {}
    t0 = time.perf_counter()
    alignment = align_dataset(root, meta.features, tasks, priors, aligner=aligner, use_cache=False, **kwargs)
    seconds = time.perf_counter() - t0
    stats = boundary_statistics(alignment, priors, read_expert_phases(root))
    entries = list(stats.values())
    n = sum(e["scored_episodes"] for e in entries)
    return {
        "aligner": aligner,
        "frame_accuracy": sum(e["frame_accuracy"] * e["scored_episodes"] for e in entries) / n,
        "boundary_error_pct": sum(e["boundary_error_pct"] * e["scored_episodes"] for e in entries) / n,
        "episodes": n,
        "seconds": seconds,
    }


def write(out: Path, rows: list[dict], args) -> None:
    out.mkdir(parents=True, exist_ok=True)
    machine = f"{platform.machine()}, python {platform.python_version()}"
    (out / "video_data.json").write_text(json.dumps({"command": " ".join(sys.argv), "machine": machine,
                                                     "rows": rows}, indent=2))
    lines = [
        "# Video + robot-state datasets: reading the camera, finding the skills",
        "",
        f"Made by `.venv/bin/python benchmarks/video_data_report.py {' '.join(sys.argv[1:])}` ({machine}). "
        f"{args.demos} demos per env, `casil-collect --images --videos --robot-state-only` (96x96 camera, seed 0).",
        "",
        "| env | frames | video MB | uint8 frame store MB | per-sample reads, frames/s | decoded once, frames/s "
        "| speed-up | equal |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        d = r["reading"]
        lines.append(f"| {r['env']} | {d['frames']} | {d['video_mb']:.1f} | {d['frame_store_mb']:.1f} "
                     f"| {d['per_sample_frames_per_s']:.0f} | {d['decoded_once_frames_per_s']:.0f} "
                     f"| {d['speedup']:.1f}x | {'yes' if d['equal_to_lerobot_dataset'] else 'NO'} |")
    lines += ["", "| env | aligner | frames right | boundary error (% of episode) | episodes | seconds |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        for a in r["skill_finding"]:
            note = " (tiny test CLIP: plumbing only)" if a["aligner"] == "clip" else ""
            lines.append(f"| {r['env']} | {a['aligner']}{note} | {100 * a['frame_accuracy']:.1f} % "
                         f"| {a['boundary_error_pct']:.1f} % | {a['episodes']} | {a['seconds']:.1f} |")
    (out / "video_data.md").write_text("\n".join(lines) + "\n")
    log(f"wrote {out / 'video_data.md'} and video_data.json")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=["fetch", "kitchen"], choices=["fetch", "kitchen", "maze"])
    p.add_argument("--demos", type=int, default=20)
    p.add_argument("--clip-model", default=None, help="a local CLIP-style folder: also score the 'clip' aligner")
    p.add_argument("--work", type=Path, default=REPO / "outputs" / "video_data")
    p.add_argument("--out", type=Path, default=REPO / "results" / "video_data")
    args = p.parse_args(argv)
    rows = []
    for env in args.envs:
        root = dataset(env, args.demos, args.work)
        log(f"{env}: reading the camera")
        row = {"env": env, "root": str(root), "reading": reading(root), "skill_finding": []}
        for aligner in ["hierarchical_hmm"] + (["clip"] if args.clip_model else []):
            log(f"{env}: aligning with {aligner}")
            row["skill_finding"].append(skill_finding(root, aligner, args.clip_model))
        rows.append(row)
        write(args.out, rows, args)


if __name__ == "__main__":
    main()
