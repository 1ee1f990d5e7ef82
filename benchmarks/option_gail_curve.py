"""Success vs env steps of the benchmark's Option-GAIL cells: lerobot-eval of every checkpoint (the H-BC start at 0)
and, per iteration, the sampled (stochastic) success and the discriminator's accuracy from progress.jsonl.

    .venv/bin/python benchmarks/option_gail_curve.py --work outputs/benchmark_obs --out results/option_gail \\
        [--compare "no absorbing end=outputs/og_v1" --compare "absorbing end only=outputs/og_v2"]

Reads `<work>/cells/option_gail__*.json` (written by `benchmarks/benchmark.py --methods option_gail ...`) and
`<work>/runs/<cell>/option_gail/progress.jsonl`; writes `<out>/option_gail_curve.png` and `<out>/option_gail.md`.
Each `--compare LABEL=WORK` draws the lerobot-eval curve of another work folder's cell for the same method, env,
demos, seed and options (any env-step budget: earlier runs of the cell, e.g. with other Option-GAIL settings)
beside it, labelled LABEL.
"""

import argparse
import json
import re
from pathlib import Path

from lerobot_casil.bench.benchmark import run_of_cell


def same_cell(name: str) -> str:
    """A cell's name without its env-step budget, so runs of other lengths match."""
    return re.sub(r"__\d+envsteps", "", name)


def eval_table(x: list, y: list) -> list[str]:
    return ["| env steps | " + " | ".join(str(v) for v in x) + " |", "|---|" + "---|" * len(x),
            "| success | " + " | ".join(f"{v:.0f} %" for v in y) + " |", ""]  # fmt: skip


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, default=Path("outputs/benchmark"))
    p.add_argument("--out", type=Path, default=Path("results/option_gail"))
    p.add_argument("--label", default="", help="what the --work run is, in the legend (e.g. 'this version')")
    p.add_argument("--compare", action="append", default=[], metavar="LABEL=WORK",
                   help="another work folder whose matching cell is drawn beside, labelled LABEL")
    args = p.parse_args(argv)
    compare = []
    for item in args.compare:
        label, sep, work = item.rpartition("=")
        if not sep or not label:
            raise SystemExit(f"--compare takes LABEL=WORK, got {item!r}")
        compare.append((label, Path(work)))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = sorted((args.work / "cells").glob("option_gail__*.json"))
    if not cells:
        raise SystemExit(f"No Option-GAIL cells in {args.work / 'cells'}; run benchmarks/benchmark.py --methods option_gail.")
    args.out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(cells), figsize=(5.5 * len(cells), 3.8), squeeze=False)
    extra = (f' --label "{args.label}"' if args.label else "") + "".join(f' --compare "{label}={work}"'
                                                                         for label, work in compare)  # fmt: skip
    lines = ["Option-GAIL from an H-BC checkpoint: lerobot-eval success of each checkpoint (env steps 0 = the H-BC "
             "start), the sampled policy's success per iteration and the discriminator's accuracy. Made by "
             f"`benchmarks/option_gail_curve.py --work {args.work} --out {args.out}{extra}`.", ""]
    for ax, path in zip(axes[0], cells, strict=True):
        cell = json.loads(path.read_text())
        progress_file = args.work / "runs" / run_of_cell(path.stem) / "option_gail" / "progress.jsonl"
        progress = [json.loads(x) for x in progress_file.read_text().splitlines()]
        x = [c["env_steps"] for c in cell["curve"]]
        y = [100 * c["success"] for c in cell["curve"]]
        ax.plot(x, y, "o-", label="lerobot-eval success (greedy)" + (f", {args.label}" if args.label else ""))
        ax.plot([r["env_steps"] for r in progress], [100 * r["sampled_success"] for r in progress], alpha=0.6,
                label="sampled success (stochastic)")
        ax.plot([r["env_steps"] for r in progress], [100 * r["discriminator_accuracy"] for r in progress], ":",
                label="discriminator accuracy")
        lines += [f"{path.stem}: {cell['env_steps']} env steps in {cell['option_gail_s'] / 60:.1f} min of Option-GAIL "
                  f"(after {cell['train_s'] / 60:.1f} min of H-BC training), {cell['eval_episodes']} evaluation episodes",
                  "", *eval_table(x, y)]
        for (label, work), marker in zip(compare, "sv^Dx", strict=False):
            match = [q for q in sorted((work / "cells").glob("option_gail__*.json")) if same_cell(q.stem) == same_cell(path.stem)]
            if not match:
                continue
            old = json.loads(match[0].read_text())
            ox, oy = [c["env_steps"] for c in old["curve"]], [100 * c["success"] for c in old["curve"]]
            ax.plot(ox, oy, f"{marker}--", alpha=0.7, label=f"lerobot-eval success, {label}")
            lines += [f"{label} ({match[0]}): {old['env_steps']} env steps in {old['option_gail_s'] / 60:.1f} min",
                      "", *eval_table(ox, oy)]
        ax.set_title(f"{cell['env']}, {cell['demos']} demos" + (", perturbed" if cell.get("perturbed") else ""))
        ax.set_xlabel("env steps")
        ax.set_ylabel("%")
        ax.set_ylim(-5, 105)
        ax.legend(fontsize=6.5, loc="upper right")
    fig.tight_layout()
    fig.savefig(args.out / "option_gail_curve.png", dpi=120)
    (args.out / "option_gail.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
