"""Trained against averaged weights, checkpoint by checkpoint: the paired learning curves of `ema_decay` runs.

    .venv/bin/python benchmarks/weight_average_report.py --work outputs/kitchen_v2 --pairs casil_ema=casil \\
        bc_ema=bc --envs kitchen --demos 50 --seeds 2 --steps 12000 --curve-every 3000 --eval-episodes 100 \\
        --out results/weight_average_kitchen

A run with `--policy.ema_decay` > 0 trains exactly as the same method without it (the average is updated beside
the optimizer and never read in training), so every kept checkpoint of it holds both sets of weights: the
trained ones under the parameters' names and their moving average under `weight_average.*`. Scoring each
checkpoint both ways on the same evaluation episodes is a paired comparison with no training-seed noise between
its two sides.

Reads the averaged runs' cells (`<work>/cells/`, written by `benchmarks/benchmark.py --methods <averaged method>
--keep-checkpoints --curve-every N`). Each `AVERAGED=DEFAULT` pair names an averaged method and the method it
averages. The trained side of each checkpoint comes from the default method's cell of the same seed when that
run's checkpoint is kept and its weights are bit-identical to the averaged run's trained weights (checked tensor
by tensor). Otherwise the checkpoint is scored with `lerobot-eval --policy.ema_decay=0`, cached in
`<work>/evals/<averaged cell>__<step>__trained`. Writes `<out>/weight_average.json`, `.md` and `.png`.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from safetensors import safe_open

from lerobot_casil.bench.benchmark import METHODS, SUBTASK_ENVS, camera_size, cell_name, run_name
from lerobot_casil.bench.runs import eval_env_args, evaluate, logger

log = logger("weight-average")


def reading(point: dict) -> dict:
    return {"success": point["success"], "subtasks": point["subtasks"]}


def same_trained_weights(a: Path, b: Path) -> bool:
    """Whether checkpoint `b`'s parameters equal `a`'s tensors of the same names (`a` may hold more: its average)."""
    with safe_open(a / "model.safetensors", "pt") as fa, safe_open(b / "model.safetensors", "pt") as fb:
        return set(fb.keys()) <= set(fa.keys()) and all(fa.get_tensor(k).equal(fb.get_tensor(k)) for k in fb.keys())


def trained_curve(averaged: str, default: str, env: str, demos: int, seed: int, args) -> list[dict]:
    """[{steps, success, subtasks, source}] of the averaged run's trained weights, one entry per kept checkpoint."""
    ckpts = args.work / "runs" / run_name(averaged, env, demos, seed, args) / "checkpoints"
    default_ckpts = args.work / "runs" / run_name(default, env, demos, seed, args) / "checkpoints"
    default_cell = args.work / "cells" / f"{cell_name(default, env, demos, seed, args)}.json"
    default_curve = ({p["steps"]: p for p in json.loads(default_cell.read_text()).get("training_curve", [])}
                     if default_cell.is_file() else {})  # fmt: skip
    curve = []
    for folder in sorted(p for p in ckpts.iterdir() if p.name.isdigit()):
        steps, model = int(folder.name), folder / "pretrained_model"
        twin = default_ckpts / folder.name / "pretrained_model"
        if steps in default_curve and twin.is_dir() and same_trained_weights(model, twin):
            p = default_curve[steps]
            curve.append({"steps": steps, "success": p["success"], "subtasks": p["subtasks"],
                          "source": f"{default} cell (bit-identical trained weights)"})
            continue
        scored = args.work / "evals" / f"{cell_name(averaged, env, demos, seed, args)}__{folder.name}__trained"
        if (scored / "eval_info.json").is_file():
            overall = json.loads((scored / "eval_info.json").read_text())["overall"]
        else:
            log(f"{averaged} {env} seed {seed}: scoring the step-{steps} checkpoint's trained weights")
            overall = evaluate(model, env, args.eval_episodes, args.eval_seed, scored, "weight-average",
                               [*eval_env_args(camera_size(args), args.perturb), "--policy.ema_decay=0"],
                               videos=args.observations == "camera")
        curve.append({"steps": steps, "success": overall["pc_success"] / 100.0,
                      "subtasks": overall["avg_sum_reward"] if env in SUBTASK_ENVS else None,
                      "source": "lerobot-eval --policy.ema_decay=0"})
    return curve


def paired_rows(args) -> list[dict]:
    rows = []
    for averaged, default in args.pairs:
        for env in args.envs:
            for demos in args.demos:
                for seed in range(1000, 1000 + args.seeds):
                    cell = args.work / "cells" / f"{cell_name(averaged, env, demos, seed, args)}.json"
                    if not cell.is_file():
                        raise SystemExit(f"No cell {cell}: run benchmarks/benchmark.py --methods {averaged} --envs {env} "
                                         f"--demos {demos} --seeds {args.seeds} --keep-checkpoints with these options "
                                         "first.")
                    average = {p["steps"]: p for p in json.loads(cell.read_text())["training_curve"]}
                    trained = trained_curve(averaged, default, env, demos, seed, args)
                    rows.append({"method": averaged, "default": default, "env": env, "demos": demos, "seed": seed,
                                 "points": [{"steps": t["steps"], "trained": reading(t),
                                             "averaged": reading(average[t["steps"]]), "source": t["source"]}
                                            for t in trained if t["steps"] in average]})
    return rows


def mean_over_seeds(rows: list[dict], side: str, key: str) -> dict:
    """{(method, env, demos): {steps: (mean, std, seeds)}} of one side's (trained / averaged) `key` over seeds
    (mean and std None where the env has no such reading, e.g. fetch's subtasks)."""
    groups: dict = {}
    for r in rows:
        for p in r["points"]:
            groups.setdefault((r["method"], r["env"], r["demos"]), {}).setdefault(p["steps"], []).append(p[side][key])
    return {group: {s: (None, None, len(v)) if None in v else (float(np.mean(v)), float(np.std(v)), len(v))
                    for s, v in sorted(by_step.items())}
            for group, by_step in groups.items()}  # fmt: skip


def fmt(point: dict) -> str:
    text = f"{100 * point['success']:.0f} %"
    return text if point["subtasks"] is None else f"{text} ({point['subtasks']:.2f})"


def fmt_mean(success: tuple, subtasks: tuple | None) -> str:
    text = f"{100 * success[0]:.1f} +- {100 * success[1]:.1f} %"
    return text if subtasks is None else f"{text} ({subtasks[0]:.2f})"


def markdown(rows: list[dict], command: str) -> list[str]:
    steps = sorted({p["steps"] for r in rows for p in r["points"]})
    lines = ["Each kept checkpoint of a weight-averaging run scored with its trained weights and with their moving "
             "average, on the same evaluation episodes (a paired comparison): success, and on kitchen and maze the "
             "mean subtasks completed (of 4), trained -> averaged. Made by", "", f"    {command}", "",
             "| run | " + " | ".join(f"{s}" for s in steps) + " steps |", "|---|" + "---|" * len(steps)]  # fmt: skip
    for r in rows:
        at = {p["steps"]: p for p in r["points"]}
        cells = [f"{fmt(at[s]['trained'])} -> {fmt(at[s]['averaged'])}" if s in at else "" for s in steps]
        lines.append(f"| {r['method']} ({r['default']} trained), {r['env']}, {r['demos']} demos, seed {r['seed']} | "
                     + " | ".join(cells) + " |")
    means = {(side, key): mean_over_seeds(rows, side, key) for side in ("trained", "averaged")
             for key in ("success", "subtasks")}  # fmt: skip
    for group in means["trained", "success"]:
        env, cells = group[1], []
        for s in steps:
            if s not in means["trained", "success"][group]:
                cells.append("")
                continue
            side = {name: fmt_mean(means[name, "success"][group][s],
                                   means[name, "subtasks"][group][s] if env in SUBTASK_ENVS else None)
                    for name in ("trained", "averaged")}  # fmt: skip
            cells.append(f"{side['trained']} -> **{side['averaged']}** [{means['trained', 'success'][group][s][2]}]")
        lines.append(f"| {group[0]}, {env}, {group[2]} demos, mean over seeds | " + " | ".join(cells) + " |")
    sources = sorted({p["source"] for r in rows for p in r["points"]})
    return lines + ["", "Trained side from: " + "; ".join(sources) + ".", ""]


def plot(rows: list[dict], path: Path) -> None:
    """One panel per (env, demos): each averaged method's mean over seeds, trained (dashed, hollow markers) and
    averaged (solid, filled markers)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["env"], r["demos"]) for r in rows})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.4 * len(panels), 3.5), squeeze=False)
    for ax, (env, demos) in zip(axes[0], panels, strict=True):
        key = "subtasks" if env in SUBTASK_ENVS else "success"
        scale = 1 if env in SUBTASK_ENVS else 100
        sides = {side: mean_over_seeds(rows, side, key) for side in ("trained", "averaged")}
        for i, group in enumerate(sides["trained"]):
            if group[1:] != (env, demos):
                continue
            for side, style, face in (("trained", "--", "white"), ("averaged", "-", f"C{i}")):
                x = list(sides[side][group])
                mean, std = (scale * np.array([v[j] for v in sides[side][group].values()]) for j in range(2))
                ax.plot(x, mean, style, marker="o", markerfacecolor=face, color=f"C{i}",
                        label=f"{group[0]}: {side} weights")
                if side == "averaged":
                    ax.fill_between(x, mean - std, mean + std, color=f"C{i}", alpha=0.12)
        ax.set_title(f"{env}, {demos} demos")
        ax.set_xlabel("training steps")
        ax.set_ylabel("subtasks completed (of 4)" if env in SUBTASK_ENVS else "success (%)")
        ax.legend(fontsize=6, handlelength=3.5)  # long enough handles to show the dashes
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parse_pair(text: str) -> tuple[str, str]:
    averaged, sep, default = text.partition("=")
    if not sep or averaged not in METHODS or default not in METHODS:
        raise argparse.ArgumentTypeError(f"--pairs takes AVERAGED=DEFAULT with benchmark methods, got {text!r}")
    return averaged, default


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, required=True, help="the benchmark work folder of the averaged runs")
    p.add_argument("--pairs", nargs="+", type=parse_pair, required=True, metavar="AVERAGED=DEFAULT")
    p.add_argument("--envs", nargs="+", required=True)
    p.add_argument("--demos", nargs="+", type=int, required=True)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--steps", type=int, required=True)
    p.add_argument("--curve-every", type=int, required=True)
    p.add_argument("--eval-episodes", type=int, required=True)
    p.add_argument("--eval-seed", type=int, default=1000)
    p.add_argument("--perturb", action="store_true")
    p.add_argument("--out", type=Path, default=Path("results/weight_average"))
    args = p.parse_args(argv)
    # The benchmark's naming reads these; a weight-average report covers state-observation runs at the default lr.
    args.observations, args.image_size, args.lr, args.option_gail_env_steps = "state", 64, None, 0
    command = "benchmarks/weight_average_report.py " + " ".join(sys.argv[1:] if argv is None else argv)
    rows = paired_rows(args)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "weight_average.json").write_text(json.dumps({"command": command, "rows": rows}, indent=2))
    (args.out / "weight_average.md").write_text("\n".join(markdown(rows, command)))
    plot(rows, args.out / "weight_average.png")
    log(f"wrote {args.out / 'weight_average.md'}, .json and .png")


if __name__ == "__main__":
    main()
