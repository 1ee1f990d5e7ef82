"""Success vs env steps of the benchmark's Option-GAIL cells: lerobot-eval of every checkpoint (the H-BC start at 0)
and, per iteration, the sampled (stochastic) success and the discriminator's accuracy from progress.jsonl.

    .venv/bin/python benchmarks/option_gail_curve.py --work outputs/benchmark_obs --out results/option_gail
        [--before outputs/og_v1 --before-label "no absorbing end"]

Reads `<work>/cells/option_gail__*.json` (written by `benchmarks/benchmark.py --methods option_gail ...`) and
`<work>/runs/<cell>/option_gail/progress.jsonl`; writes `<out>/option_gail_curve.png` and `<out>/option_gail.md`.
`--before` names another work folder whose cells of the same name are drawn beside them (an earlier run of the
same cell, e.g. with other Option-GAIL settings), with `--before-label` saying what differs.
"""

import argparse
import json
from pathlib import Path


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, default=Path("outputs/benchmark"))
    p.add_argument("--out", type=Path, default=Path("results/option_gail"))
    p.add_argument("--before", type=Path, default=None, help="work folder of an earlier run of the same cells")
    p.add_argument("--before-label", default="earlier run")
    args = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = sorted((args.work / "cells").glob("option_gail__*.json"))
    if not cells:
        raise SystemExit(f"No Option-GAIL cells in {args.work / 'cells'}; run benchmarks/benchmark.py --methods option_gail.")
    args.out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(cells), figsize=(5.5 * len(cells), 3.6), squeeze=False)
    before = f" --before {args.before} --before-label '{args.before_label}'" if args.before else ""
    lines = ["Option-GAIL from an H-BC checkpoint: lerobot-eval success of each checkpoint (env steps 0 = the H-BC "
             "start), the sampled policy's success per iteration and the discriminator's accuracy. Made by "
             f"`benchmarks/option_gail_curve.py --work {args.work} --out {args.out}{before}`.", ""]
    for ax, path in zip(axes[0], cells, strict=True):
        cell = json.loads(path.read_text())
        progress = [json.loads(x) for x in (args.work / "runs" / path.stem / "option_gail" / "progress.jsonl")
                    .read_text().splitlines()]  # fmt: skip
        x = [c["env_steps"] for c in cell["curve"]]
        y = [100 * c["success"] for c in cell["curve"]]
        ax.plot(x, y, "o-", label="lerobot-eval success (greedy)")
        ax.plot([r["env_steps"] for r in progress], [100 * r["sampled_success"] for r in progress], alpha=0.6,
                label="sampled success (stochastic)")
        ax.plot([r["env_steps"] for r in progress], [100 * r["discriminator_accuracy"] for r in progress], ":",
                label="discriminator accuracy")
        earlier = args.before / "cells" / path.name if args.before else None
        if earlier is not None and earlier.is_file():
            old = json.loads(earlier.read_text())
            ox, oy = [c["env_steps"] for c in old["curve"]], [100 * c["success"] for c in old["curve"]]
            ax.plot(ox, oy, "s--", color="grey", label=f"lerobot-eval success, {args.before_label}")
            lines += [f"{args.before_label} ({args.before}): {old['env_steps']} env steps in "
                      f"{old['option_gail_s'] / 60:.1f} min", "", "| env steps | " + " | ".join(str(v) for v in ox) + " |",
                      "|---|" + "---|" * len(ox), "| success | " + " | ".join(f"{v:.0f} %" for v in oy) + " |", ""]
        ax.set_title(f"{cell['env']}, {cell['demos']} demos" + (", perturbed" if cell.get("perturbed") else ""))
        ax.set_xlabel("env steps")
        ax.set_ylabel("%")
        ax.set_ylim(-5, 105)
        ax.legend(fontsize=7)
        lines += [f"{path.stem}: {cell['env_steps']} env steps in {cell['option_gail_s'] / 60:.1f} min of Option-GAIL "
                  f"(after {cell['train_s'] / 60:.1f} min of H-BC training), {cell['eval_episodes']} evaluation episodes",
                  "", "| env steps | " + " | ".join(str(s) for s in x) + " |", "|---|" + "---|" * len(x),
                  "| success | " + " | ".join(f"{v:.0f} %" for v in y) + " |", ""]
    fig.tight_layout()
    fig.savefig(args.out / "option_gail_curve.png", dpi=120)
    (args.out / "option_gail.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
