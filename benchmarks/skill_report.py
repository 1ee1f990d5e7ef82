"""The skills of a trained CasIL checkpoint, seen two ways: does its cognition generator recognise the skills of
demos it never saw, and do its rollouts run the skills in the human order with durations like the demos?

    casil-rollout --policy.path CKPT --env kitchen --episodes 20 --out outputs/rollouts/kitchen
    .venv/bin/python benchmarks/skill_report.py --policy.path CKPT --env kitchen \\
        --rollouts outputs/rollouts/kitchen --out results/skills/kitchen

1. Held-out demos: `--held-out` new expert demos (collection seed `--held-out-seed`, not the training seed 0)
   are aligned with the checkpoint's priors by its own aligner; for every frame the generator predicts the
   skill from the goal and the observations of the skill so far with the option chain hidden (with the chain
   known, as at run time, the next skill is nearly given; that accuracy is reported too) -> `confusion.png`
   (rows: aligned skill, columns: predicted), per-frame accuracy.
2. `timelines.png`: the held-out demos' aligned skills (top) and the rollouts' skills (bottom, from
   casil-rollout's `episode_*_skills.json`), one colour per skill of the prior, on a common step axis.
3. `skills.md` / `skills.json`: accuracy, per-skill recall, mean duration of each skill in demos vs rollouts,
   and the share of rollouts whose skills follow the prior order.
The success-vs-demos plot is the benchmark's (`benchmarks/benchmark.py` writes `success_vs_demos.png`).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]


def held_out_dataset(env: str, n: int, seed: int, work: Path) -> Path:
    from lerobot_casil.bench.collect import collect

    root = work / f"heldout_{env}_{n}_seed{seed}"
    if not (root / "meta" / "info.json").exists():
        print(f"[skill_report] collecting {n} held-out {env} demos (seed {seed}) into {root}", flush=True)
        collect(env, n, root, f"local/heldout_{env}", seed=seed, progress=False)
    return root


def confusion_on(policy, pre, root: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Confusion matrices (aligned x predicted position; chain hidden, chain known) on the dataset at `root`."""
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/heldout", root=root)
    policy.attach_dataset(meta)  # align the held-out demos with the checkpoint's priors and aligner
    prior = policy.config.task_priors[policy.tasks[0]]
    position = torch.tensor([prior.index(o) if o in prior else -1 for o in policy.options])
    ds = LeRobotDataset("local/heldout", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    loader = torch.utils.data.DataLoader(ds, batch_size=64, shuffle=False, num_workers=0)
    k = len(prior)
    hidden, known = np.zeros((k, k), dtype=int), np.zeros((k, k), dtype=int)
    policy.eval()
    for batch in loader:
        batch = pre(batch)
        for matrix, hide in ((hidden, True), (known, False)):
            aligned, predicted = policy.cognition_predictions(batch, hide_chain=hide)
            np.add.at(matrix, (position[aligned].numpy(), position[predicted].clamp(min=0).numpy()), 1)
    segments = {int(ep): (list(starts), int(policy.alignment.lengths[ep]))
                for ep, starts in policy.alignment.starts.items()}
    return hidden, known, segments


def rollout_segments(folder: Path) -> list[tuple[list[int], list[int], int]]:
    """(switch steps, skill positions, episode length) of each casil-rollout episode in `folder`."""
    out = []
    for path in sorted(folder.glob("episode_*_skills.json"), key=lambda p: int(p.stem.split("_")[1])):
        r = json.loads(path.read_text())
        out.append(([s["step"] for s in r["switches"]], [s["skill_index"] for s in r["switches"]], r["steps"]))
    return out


def durations(starts: list[int], positions: list[int], length: int, k: int) -> list[list[int]]:
    bounds = [*starts, length]
    per = [[] for _ in range(k)]
    for i, pos in enumerate(positions):
        if 0 <= pos < k:
            per[pos].append(bounds[i + 1] - bounds[i])
    return per


def plot(matrix, prior, demo_segments, rollouts, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(prior)
    fig, ax = plt.subplots(figsize=(1.2 * k + 3, 1.0 * k + 2))
    norm = matrix / np.maximum(matrix.sum(1, keepdims=True), 1)
    ax.imshow(norm, cmap="Blues", vmin=0, vmax=1)
    for i in range(k):
        for j in range(k):
            ax.text(j, i, f"{100 * norm[i, j]:.0f}%", ha="center", va="center", fontsize=8,
                    color="white" if norm[i, j] > 0.5 else "black")
    labels = [f"{i + 1}. {s[:32]}" for i, s in enumerate(prior)]
    ax.set_xticks(range(k), labels, rotation=30, ha="right", fontsize=7)
    ax.set_yticks(range(k), labels, fontsize=7)
    ax.set_xlabel("predicted by the cognition generator")
    ax.set_ylabel("aligned skill")
    ax.set_title("Cognition on held-out demos, option chain hidden (row-normalised)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "confusion.png", dpi=120)
    plt.close(fig)

    rows = [("demo", s, list(range(len(s))), n) for s, n in demo_segments] + [("rollout", *r) for r in rollouts]
    fig, ax = plt.subplots(figsize=(10, 0.22 * len(rows) + 1.5))
    for y, (kind, starts, positions, length) in enumerate(rows):
        bounds = [*starts, length]
        for i, pos in enumerate(positions):
            ax.barh(y, bounds[i + 1] - bounds[i], left=bounds[i], height=0.8, color=PALETTE[pos % len(PALETTE)],
                    alpha=1.0 if kind == "rollout" else 0.6)
    ax.axhline(len(demo_segments) - 0.5, color="black", lw=1)
    ax.set_yticks([len(demo_segments) / 2 - 0.5, len(demo_segments) + len(rollouts) / 2 - 0.5],
                  ["held-out demos\n(aligned)", "rollouts"] if rollouts else ["held-out demos\n(aligned)", ""])
    ax.invert_yaxis()
    ax.set_xlabel("step")
    handles = [plt.Rectangle((0, 0), 1, 1, color=PALETTE[i % len(PALETTE)]) for i in range(k)]
    ax.legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.25), ncol=min(k, 4))
    ax.set_title("Skill timelines: demos vs rollouts", fontsize=9)
    fig.tight_layout()
    fig.savefig(out / "timelines.png", dpi=120)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy.path", dest="policy_path", type=Path, required=True)
    p.add_argument("--env", choices=["kitchen", "fetch", "maze"], required=True)
    p.add_argument("--held-out", type=int, default=10, help="held-out demos to score the generator on")
    p.add_argument("--held-out-seed", type=int, default=7, help="collection seed of the held-out demos")
    p.add_argument("--rollouts", type=Path, default=None, help="a casil-rollout output folder")
    p.add_argument("--work", type=Path, default=REPO / "outputs" / "skill_report")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")

    from lerobot_casil.bench.rollouts import load_policy

    policy, pre, _ = load_policy(args.policy_path)
    prior = policy.config.task_priors[policy.tasks[0]]
    k = len(prior)
    matrix, known, demo_segs = confusion_on(policy, pre, held_out_dataset(args.env, args.held_out, args.held_out_seed,
                                                                   args.work))
    rollouts = rollout_segments(args.rollouts) if args.rollouts else []
    demo_dur = [[] for _ in range(k)]
    for starts, length in demo_segs.values():
        for pos, d in enumerate(durations(starts, list(range(len(starts))), length, k)):
            demo_dur[pos] += d
    roll_dur = [[] for _ in range(k)]
    in_order = 0
    for starts, positions, length in rollouts:
        for pos, d in enumerate(durations(starts, positions, length, k)):
            roll_dur[pos] += d
        in_order += int(positions == list(range(len(positions))))
    accuracy = float(np.trace(matrix) / max(matrix.sum(), 1))
    accuracy_known = float(np.trace(known) / max(known.sum(), 1))
    recall = (np.diag(matrix) / np.maximum(matrix.sum(1), 1)).tolist()
    result = {
        "policy": str(args.policy_path), "env": args.env, "held_out_demos": args.held_out,
        "held_out_seed": args.held_out_seed, "aligner": policy.config.aligner, "skills": prior,
        "confusion": matrix.tolist(), "frame_accuracy": accuracy, "recall": recall,
        "confusion_chain_known": known.tolist(), "frame_accuracy_chain_known": accuracy_known,
        "demo_mean_duration": [float(np.mean(d)) if d else None for d in demo_dur],
        "rollout_mean_duration": [float(np.mean(d)) if d else None for d in roll_dur],
        "rollouts": len(rollouts), "rollouts_in_prior_order": in_order,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    plot(matrix, prior, list(demo_segs.values()), rollouts, args.out)
    (args.out / "skills.json").write_text(json.dumps(result, indent=2))
    lines = [
        f"# Skills of `{args.policy_path}` on {args.env}", "",
        f"Made by `benchmarks/skill_report.py` on {args.held_out} held-out demos (collection seed "
        f"{args.held_out_seed}, aligned by `{policy.config.aligner}`) and {len(rollouts)} casil-rollout episodes.",
        "", f"Cognition generator per-frame accuracy on the held-out demos, option chain hidden: "
        f"{100 * accuracy:.1f} % (chance {100 / k:.0f} %); with the chain known: {100 * accuracy_known:.1f} %. "
        f"Rollouts whose skills follow the prior order: {in_order} / {len(rollouts)}. Recall below: chain hidden.",
        "",
        "| skill | recall | mean duration, demos (aligned) | mean duration, rollouts |", "|---|---|---|---|",
    ]
    for i, s in enumerate(prior):
        dd, rd = result["demo_mean_duration"][i], result["rollout_mean_duration"][i]
        lines.append(f"| {i + 1}. {s} | {100 * recall[i]:.1f} % | {dd:.1f} | {'-' if rd is None else f'{rd:.1f}'} |")
    (args.out / "skills.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"[skill_report] wrote {args.out} (confusion.png, timelines.png, skills.md, skills.json)")


if __name__ == "__main__":
    main()
