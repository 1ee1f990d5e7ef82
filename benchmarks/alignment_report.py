"""Cognition fidelity: how well each aligner finds the human-named skills in unlabeled demos.

    .venv/bin/python benchmarks/alignment_report.py [--envs fetch kitchen maze] [--demos 20 50 100]
        [--aligners controller_em hmm uniform] [--work data/alignment_report] [--out results/alignment]
        [--seed 0] [--no-robustness] [--cost-lengths 250 500 1000 2000 5000]

For every env it collects (once, reused later) a state-only dataset of max(--demos) expert demos with
`casil-collect`'s code (`--seed`, default 0; seed S > 0 goes to <work>/<env>_seed<S>), then scores every aligner on
the first 20 / 50 / 100 episodes against the expert's true phases (the separate phase file, never read by training):
per-frame skill accuracy and mean absolute boundary error, in frames and in % of the episode length.

Robustness (default aligner, 50 demos; `--no-robustness` skips it and the diagnostic): paraphrased priors, one extra
skill line that never happens, the skills listed in the wrong order, and K = 1. Accuracy there is per frame by skill
*identity* (is the frame given the text of the skill the expert was doing), so a wrongly ordered list scores as the
names it puts on the frames.

Diagnostic: `controller_em` started from the true phases instead of equal segments (if it stays near the
truth, its model is right and only its search is not).

Cost: alignment time per episode for synthetic episodes of T = 250 ... 5000 frames (K = 4, kitchen-sized
features), which should grow linearly in T * K (`--cost-lengths` with no values skips it).

Writes <out>/alignment.json and <out>/alignment.md. The "clip" aligner needs a pretrained CLIP checkpoint,
which cannot be downloaded on an offline machine; pass `--aligners clip --clip-model <folder>` and datasets
with images (`--images`) to score it where one is available.
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from lerobot_casil.alignment import DEFAULT_CLIP_MODEL, Alignment, align_dataset, load_episode_arrays, starts_to_labels
from lerobot_casil.alignment.controller_em import controller_em_align
from lerobot_casil.alignment.scoring import PHASES_FILENAME, true_starts
from lerobot_casil.bench.alignment_cost import cost
from lerobot_casil.bench.collect import ENVS, collect, reuse_or_build

PARAPHRASES = {
    "fetch": [
        "Position the gripper over the cube.",
        "Descend and close the fingers on the cube.",
        "Bring the cube over to the goal.",
        "Keep the cube still at the goal.",
    ],
    "kitchen": [
        "Pull the microwave open.",
        "Put the kettle on the back burner.",
        "Turn on the light.",
        "Push the sliding cabinet open.",
    ],
    "maze": [
        "Head for the room in the north-west.",
        "Now go down to the south-east room.",
        "Continue to the room in the north-east.",
        "Finish in the south-west room.",
    ],
}
EXTRA_SKILL = "Wave at the camera."
GOAL_ERROR_PCT, GOAL_ACCURACY = 3.0, 0.95


def dataset(env: str, episodes: int, work: Path, images: bool, seed: int = 0) -> Path:
    # The seed is in the folder name, so a dataset of another seed is never reused by mistake.
    root = work / f"{env}{'_images' if images else ''}{f'_seed{seed}' if seed else ''}"
    build = lambda: collect(env, episodes, root, f"local/casil_{env}", seed=seed, images=images, progress=False)  # noqa: E731
    return reuse_or_build(root, episodes, build, env)


def score(result, phases: dict, canonical: list[int]) -> dict:
    """Accuracy by skill identity; `canonical[i]` is the true phase that prior line i names (-1: none)."""
    acc, err, err_pct = [], [], []
    for ep, starts in result.starts.items():
        true = np.asarray(phases[str(ep)])
        labels = np.asarray(canonical)[starts_to_labels(np.array(starts), len(true))]
        acc.append(float((labels == true).mean()))
        k = int(true.max()) + 1
        if len(starts) == k and canonical == list(range(k)) and k > 1:
            e = float(np.abs(true_starts(true, k)[1:] - np.array(starts[1:])).mean())
            err.append(e)
            err_pct.append(100 * e / len(true))
    out = {"frame_accuracy": float(np.mean(acc)), "worst_episode_accuracy": float(np.min(acc))}
    if err:
        out.update(boundary_error_frames=float(np.mean(err)), boundary_error_pct=float(np.mean(err_pct)))
    return out


def run_env(env: str, args) -> tuple[list, list]:
    root = dataset(env, max(args.demos), args.work, args.images, args.seed)
    meta = LeRobotDatasetMetadata("local/report", root=root)
    tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
    (task,) = tasks.values()
    priors = ENVS[env](False, 96, 0.0, 0).priors
    phases = json.loads((root / PHASES_FILENAME).read_text())
    identity = list(range(len(priors)))
    rows = []
    for aligner in args.aligners:
        for n in args.demos:
            t0 = time.perf_counter()
            result = align_dataset(
                root,
                meta.features,
                tasks,
                {task: priors},
                aligner=aligner,
                use_cache=False,
                episodes=list(range(n)),
                alignment_model=args.clip_model,
            )
            seconds = time.perf_counter() - t0
            row = {"env": env, "aligner": aligner, "demos": n, "seconds": seconds, **score(result, phases, identity)}
            rows.append(row)
            print(f"[alignment_report] {row}", flush=True)
    if not args.robustness:
        return rows, []
    cases = {
        "canonical priors": (priors, identity),
        "paraphrased priors": (PARAPHRASES[env], identity),
        "extra skill that never happens": (priors[:2] + [EXTRA_SKILL] + priors[2:], [0, 1, -1, 2, 3]),
        "wrong order (reversed)": (priors[::-1], identity[::-1]),
        "K = 1 (one line)": ([priors[0]], [0]),
    }
    robust = []
    n = min(50, max(args.demos))
    # Diagnostic: is the truth a fixed point of the default aligner's EM (model right, search wrong) or not?
    eps = load_episode_arrays(root, meta.features)
    truth = [true_starts(phases[str(e)], len(priors)) for e in range(n)]
    starts, _ = controller_em_align(
        [eps[e]["frames"] for e in range(n)],
        len(priors),
        eps[0]["action_dim"],
        init_starts=truth,
        event_columns=eps[0]["env_columns"],
        search=False,  # EM's fixed point near the truth, not where the boundary search would take it
    )
    fixed = Alignment(
        starts={e: list(s) for e, s in enumerate(starts)},
        lengths={e: len(eps[e]["frames"]) for e in range(n)},
        tasks={e: task for e in range(n)},
        aligner="controller_em",
    )
    row = {
        "env": env,
        "case": "controller_em started from the true phases (diagnostic)",
        "aligner": "controller_em",
        "demos": n,
        **score(fixed, phases, identity),
    }
    robust.append(row)
    print(f"[alignment_report] {row}", flush=True)
    for case, (case_priors, canonical) in cases.items():
        result = align_dataset(
            root,
            meta.features,
            tasks,
            {task: case_priors},
            aligner=args.aligners[0],
            use_cache=False,
            episodes=list(range(n)),
            alignment_model=args.clip_model,
        )
        row = {"env": env, "case": case, "aligner": args.aligners[0], "demos": n, **score(result, phases, canonical)}
        robust.append(row)
        print(f"[alignment_report] {row}", flush=True)
    return rows, robust


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=sorted(ENVS), choices=sorted(ENVS))
    p.add_argument("--demos", nargs="+", type=int, default=[20, 50, 100])
    p.add_argument("--aligners", nargs="+", default=["controller_em", "hmm", "uniform"])
    p.add_argument("--clip-model", default=DEFAULT_CLIP_MODEL)
    p.add_argument("--images", action="store_true", help="collect datasets with camera images (for 'clip')")
    p.add_argument("--cost-lengths", nargs="*", type=int, default=[250, 500, 1000, 2000, 5000])
    p.add_argument("--work", type=Path, default=Path("data/alignment_report"))
    p.add_argument("--out", type=Path, default=Path("results/alignment"))
    p.add_argument("--seed", type=int, default=0, help="collection seed of the datasets")
    p.add_argument(
        "--robustness",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="score the robustness cases and the from-truth diagnostic (each reruns a 50-demo alignment)",
    )
    args = p.parse_args()
    rows, robust = [], []
    for env in args.envs:
        r, rb = run_env(env, args)
        rows += r
        robust += rb
    costs = cost(args.cost_lengths, aligner=args.aligners[0]) if args.cost_lengths else []
    machine = f"{platform.machine()}, python {platform.python_version()}"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "alignment.json").write_text(
        json.dumps(
            {
                "demos": args.demos,
                "seed": args.seed,
                "machine": machine,
                "rows": rows,
                "robustness": robust,
                "cost": costs,
            },
            indent=2,
        )
    )

    def check(r):
        ok = r.get("boundary_error_pct", 100) <= GOAL_ERROR_PCT and r["frame_accuracy"] >= GOAL_ACCURACY
        return "yes" if ok else "no"

    lines = [
        f"Alignment vs the expert's true phases (state-only demos of `casil-collect`, seed {args.seed}; first N "
        "episodes). "
        f"Goal: boundary error <= {GOAL_ERROR_PCT:g} % of the episode and per-frame accuracy >= "
        f"{100 * GOAL_ACCURACY:g} %. Made by `benchmarks/alignment_report.py` on {machine}.",
        "",
        "| env | aligner | demos | frame accuracy | worst episode | boundary error (frames) | boundary error (% of episode) "
        "| meets goal | time (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['env']} | {r['aligner']} | {r['demos']} | {100 * r['frame_accuracy']:.1f} % | "
        f"{100 * r['worst_episode_accuracy']:.1f} % | {r['boundary_error_frames']:.2f} | {r['boundary_error_pct']:.2f} % | "
        f"{check(r)} | {r['seconds']:.1f} |"
        for r in rows
    ]
    lines += [
        "",
        "Robustness (accuracy by skill identity: the frame gets the text of what the expert was doing):",
        "",
        "| env | case | aligner | demos | frame accuracy |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['env']} | {r['case']} | {r['aligner']} | {r['demos']} | {100 * r['frame_accuracy']:.1f} % |"
        for r in robust
    ]
    if costs:
        lines += [
            "",
            "Cost of the default aligner (synthetic episodes, K = 4, 39 state + 9 action dims):",
            "",
            "| T | seconds per episode | microseconds per frame x skill |",
            "|---|---|---|",
        ]
        lines += [f"| {c['T']} | {c['seconds_per_episode']:.3f} | {c['us_per_frame_skill']:.2f} |" for c in costs]
    (args.out / "alignment.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
