"""Rollouts on kitchen orders never demonstrated: does a new prior alone steer each method (issue 24)?

    .venv/bin/python benchmarks/prior_order_rollouts.py --seeds 1000 1001 1002
    .venv/bin/python benchmarks/prior_order_rollouts.py --seeds 1000 --seen-orders 0123 --episodes 50  # a cheap first look

Training data: `casil_kitchen` expert demos in 20 of the 24 subtask orders, 5 per order (the decision report's
`benchmarks/prior_order_report.py` data: collection seed 0, 360-step episodes, one task string and prior per
order). Every method is trained by `lerobot-train` with its benchmark config on that dataset, so it sees each
order's task string: CasIL and CasIL w/o Cognition with their default aligner (they find the skills
themselves), BC and H-BC with the goal text's embedding (the same text encoder), so a new task string is a
new input for them too.

Evaluation: `lerobot-eval --env.type=casil_kitchen --env.order=O --env.episode_length=360` for each held-out
order (0213, 2013, 3012, 3210) and each seen order asked for. The env's task string says the order; its
reward counts only subtasks done in that order, so `avg_sum_reward` is the number of subtasks done in the
commanded order, and success is all four in order. CasIL reads the held-out tasks' priors from
`--policy.extra_priors_path` (written here from `kitchen_task`); `casil_commanded` is the same CasIL
checkpoint with `--policy.skill_order='[0,1,2,3]'` (each task's prior, slot by slot: the upper bound of
what following the prior can give with this low level).

Resumable: each training run is kept under `<work>/runs/`, each evaluation is `<work>/cells/<name>.json`;
`--report-only` writes the report from the cells cached so far (e.g. an upper-bound variant run for fewer
seeds than the methods). Writes `<out>/prior_order_rollouts.json` and `<out>/prior_order_rollouts.md`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.prior_order_report import HELD_OUT, dataset, orders_except  # noqa: E402
from lerobot_casil.bench.benchmark import METHODS  # noqa: E402
from lerobot_casil.bench.runs import BIN, LOCAL_TRAIN_ARGS, evaluate, logger, run_cli  # noqa: E402

log = logger("prior_order_rollouts")

# name -> (row label, benchmark method trained, extra lerobot-eval options)
VARIANTS = {
    "casil": ("CasIL (generator alone)", "casil", []),
    "casil_commanded": ("CasIL + skill_order (prior slot by slot)", "casil", ["--policy.skill_order=[0,1,2,3]"]),
    "casil_wo_cognition": ("CasIL w/o Cognition", "casil_wo_cognition", []),
    "bc": ("BC (goal text)", "bc", []),
    "hbc": ("H-BC (goal text)", "hbc", []),
    # the dataset's subtask rows are the expert's true phases (written by the decision report's collection)
    "casil_oracle": ("CasIL, the expert's true phases as labels (upper bound, not a method)", "casil_oracle", []),
}
DEFAULT_VARIANTS = ["casil", "casil_commanded", "casil_wo_cognition", "bc", "hbc"]
EPISODE_LENGTH = 360


def held_out_priors(folder: Path) -> Path:
    """One prior file per held-out order, each with its task header: what `--policy.extra_priors_path` reads."""
    from lerobot_casil.bench.envs.kitchen import kitchen_task
    from lerobot_casil.priors import write_prior_file

    for order in HELD_OUT:
        task, skills = kitchen_task([int(c) for c in order])
        write_prior_file(folder / f"kitchen_{order}.txt", task, skills)
    return folder


def train(method: str, seed: int, data: Path, args) -> Path:
    """The method's lerobot-train run on the multi-order data (kept, and reused when already finished)."""
    name = f"{method}__seed{seed}__{args.steps}steps"
    run_dir = args.work / "runs" / name
    ckpt = run_dir / "checkpoints" / "last" / "pretrained_model"
    if (run_dir / "trained.json").is_file() and (ckpt / "config.json").is_file():
        return ckpt
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    (args.work / "logs").mkdir(parents=True, exist_ok=True)
    log(f"{name}: training {args.steps} steps")
    t0 = time.perf_counter()
    run_cli([str(BIN / "lerobot-train"), *METHODS[method][1], f"--dataset.root={data}",
             "--dataset.repo_id=local/kitchen_orders", f"--output_dir={run_dir}", f"--steps={args.steps}",
             f"--save_freq={args.steps}", f"--seed={seed}", *LOCAL_TRAIN_ARGS],
            args.work / "logs" / f"{name}.train.log", "prior_order_rollouts")  # fmt: skip
    (run_dir / "trained.json").write_text(json.dumps({"train_s": time.perf_counter() - t0}))
    return ckpt


def cell_path(variant: str, seed: int, order: str, args) -> Path:
    return args.work / "cells" / f"{variant}__seed{seed}__{args.steps}steps__{order}__{args.episodes}eval.json"


def decision_path(variant: str, seed: int, order: str, args) -> Path:
    name = f"{variant}_slot_decisions__seed{seed}__{args.steps}steps__{order}__{args.decision_episodes}episodes"
    return args.work / "cells" / f"{name}.json"


def run_cell(variant: str, seed: int, order: str, ckpt: Path, priors: Path, args) -> dict:
    path = cell_path(variant, seed, order, args)
    name = path.stem
    if path.is_file():
        return json.loads(path.read_text())
    method = VARIANTS[variant][1]
    policy_args = [f"--policy.extra_priors_path={priors}"] if method.startswith("casil") else []
    log(f"{name}: evaluating {args.episodes} episodes")
    t0 = time.perf_counter()
    overall = evaluate(ckpt, "kitchen", args.episodes, args.eval_seed, args.work / "evals" / name,
                       "prior_order_rollouts", [f"--env.order={order}", f"--env.episode_length={EPISODE_LENGTH}",
                                                *policy_args, *VARIANTS[variant][2]],
                       videos=False)  # fmt: skip
    cell = {"variant": variant, "seed": seed, "order": order, "held_out": order in HELD_OUT,
            "success": overall["pc_success"] / 100.0, "ordered_subtasks": overall["avg_sum_reward"],
            "episodes": overall["n_episodes"], "eval_s": time.perf_counter() - t0}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(cell, indent=2))
    os.replace(tmp, path)  # a half-written cell never looks finished
    log(f"{name}: {cell['ordered_subtasks']:.2f} ordered subtasks, success {100 * cell['success']:.0f} %")
    return cell


def decision_cell(variant: str, seed: int, order: str, ckpt: Path, priors: Path, args) -> dict:
    """`casil-rollout` of a CasIL checkpoint on one order: how many of the generator's skill choices took the
    prior's next slot given the chain it actually ran (the issue's rollout decision accuracy)."""
    path = decision_path(variant, seed, order, args)
    name = path.stem
    if path.is_file():
        return json.loads(path.read_text())
    out = args.work / "rollouts" / name
    shutil.rmtree(out, ignore_errors=True)
    log(f"{name}: casil-rollout of {args.decision_episodes} episodes")
    run_cli([str(BIN / "casil-rollout"), "--policy.path", str(ckpt), "--env", "kitchen", "--order", order,
             "--extra-priors-path", str(priors), "--episodes", str(args.decision_episodes), "--seed",
             str(args.eval_seed), "--episode-length", str(EPISODE_LENGTH), "--no-video", "--out", str(out)],
            args.work / "logs" / f"{name}.log", "prior_order_rollouts")  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    cell = {"variant": variant, "seed": seed, "order": order, "held_out": order in HELD_OUT,
            "episodes": summary["episodes"],
            **{k: summary[k] for k in ("decisions", "next_slot_decisions", "on_track_decisions",
                                       "on_track_next_slot_decisions")}}
    path.write_text(json.dumps(cell, indent=2))
    return cell


def table(cells: list[dict], variants: list[str], seen: list[str]) -> list[str]:
    """Methods as rows; per group of orders the mean over seeds (each seed: the mean over the group's orders)."""
    groups = [("held-out orders (" + ", ".join(HELD_OUT) + ")", HELD_OUT), ("seen orders (" + ", ".join(seen) + ")", seen)]
    head = "| method | " + " | ".join(f"{g}: ordered subtasks of 4 | success" for g, _ in groups) + " | seeds |"
    lines = [head, "|---|" + "---|---|" * len(groups) + "---|"]
    for variant in variants:
        row, n_seeds = [VARIANTS[variant][0]], set()
        for _, orders in groups:
            by_seed = {}
            for c in cells:
                if c["variant"] == variant and c["order"] in orders:
                    by_seed.setdefault(c["seed"], []).append(c)
            complete = {s: v for s, v in by_seed.items() if len(v) == len(orders)}
            n_seeds.add(len(complete))
            if not complete:
                row += ["not run", "not run"]
                continue
            sub = [np.mean([c["ordered_subtasks"] for c in v]) for v in complete.values()]
            win = [100 * np.mean([c["success"] for c in v]) for v in complete.values()]
            row += [f"{np.mean(sub):.2f} +- {np.std(sub):.2f}", f"{np.mean(win):.1f} +- {np.std(win):.1f} %"]
        lines.append("| " + " | ".join(row) + f" | {'/'.join(str(n) for n in sorted(n_seeds))} |")
    return lines


def run_all(args) -> tuple[list[dict], list[dict]]:
    """Train every variant for every seed and evaluate it on every order (cached runs and cells reused)."""
    data = dataset(args.work / "train", orders_except(HELD_OUT), args.demos_per_order, seed=0)
    priors = held_out_priors(args.work / "held_out_priors")
    cells, decisions = [], []
    # Seed-major, so a stopped run leaves whole seeds of every method rather than all seeds of one.
    for seed in args.seeds:
        for variant in args.variants:
            ckpt = train(VARIANTS[variant][1], seed, data, args)
            for order in HELD_OUT + args.seen_orders:
                cells.append(run_cell(variant, seed, order, ckpt, priors, args))
                if variant in ("casil", "casil_oracle") and args.decision_episodes > 0:
                    decisions.append(decision_cell(variant, seed, order, ckpt, priors, args))
    return cells, decisions


def cached_cells(args) -> tuple[list[dict], list[dict]]:
    """The cells already under --work for the asked seeds and variants; nothing is trained or evaluated."""
    cells, decisions = [], []
    for seed in args.seeds:
        for variant in args.variants:
            for order in HELD_OUT + args.seen_orders:
                for found, path in ((cells, cell_path(variant, seed, order, args)),
                                    (decisions, decision_path(variant, seed, order, args))):
                    if path.is_file():
                        found.append(json.loads(path.read_text()))
    if not cells:
        sys.exit(f"prior_order_rollouts: no cached cells under {args.work / 'cells'} for seeds {args.seeds}, "
                 f"{args.steps} steps and {args.episodes} episodes; run without --report-only first")
    return cells, decisions


def report(cells: list[dict], decisions: list[dict], args, argv) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "prior_order_rollouts.json").write_text(json.dumps({"evaluations": cells, "decisions": decisions},
                                                                   indent=2))
    lines = [f"Made by `benchmarks/prior_order_rollouts.py {' '.join(sys.argv[1:] if argv is None else argv)}`; "
             f"{args.steps} training steps, {args.episodes} episodes per order from seed {args.eval_seed}.", "",
             *table(cells, args.variants, args.seen_orders), "", "Per order (mean over seeds):", "",
             "| method | order | held out | ordered subtasks | success | seeds |", "|---|---|---|---|---|---|"]
    for variant in args.variants:
        for order in HELD_OUT + args.seen_orders:
            mine = [c for c in cells if c["variant"] == variant and c["order"] == order]
            if not mine:
                continue
            lines.append(f"| {VARIANTS[variant][0]} | {order} | {'yes' if order in HELD_OUT else 'no'} "
                         f"| {np.mean([c['ordered_subtasks'] for c in mine]):.2f} "
                         f"| {100 * np.mean([c['success'] for c in mine]):.0f} % | {len(mine)} |")
    if decisions:
        lines += ["", f"CasIL's skill choices in `casil-rollout` ({args.decision_episodes} episodes per order): the "
                  "prior's next slot given the chain it ran (the episode's first choice included); 'on track': "
                  "the choices made with every earlier skill's subtask done in the commanded order.", "",
                  "| method | orders | seeds | choices | next slot (mean +- std over seeds) | on-track choices "
                  "| next slot when on track |", "|---|---|---|---|---|---|---|"]
        for (variant, label, held) in [(v, lab, h) for v in dict.fromkeys(d["variant"] for d in decisions)
                                       for lab, h in (("held out", True), ("seen", False))]:
            by_seed = {}
            for d in decisions:
                if d["held_out"] == held and d["variant"] == variant:
                    by_seed.setdefault(d["seed"], []).append(d)
            cols = []
            for total, right in (("decisions", "next_slot_decisions"),
                                 ("on_track_decisions", "on_track_next_slot_decisions")):
                rates = [sum(d[right] for d in v) / max(1, sum(d[total] for d in v)) for v in by_seed.values()]
                cols += [str(sum(d[total] for v in by_seed.values() for d in v)),
                         f"{100 * np.mean(rates):.1f} +- {100 * np.std(rates):.1f} %"]
            lines.append(f"| {VARIANTS[variant][0]} | {label} | {len(by_seed)} | " + " | ".join(cols) + " |")
    (args.out / "prior_order_rollouts.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, default=Path("outputs/prior_order"),
                   help="shared with prior_order_report.py: its train/ dataset is reused")
    p.add_argument("--out", type=Path, default=Path("results/prior_order_rollouts"))
    p.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, choices=list(VARIANTS))
    p.add_argument("--seeds", type=int, nargs="+", default=[1000], help="training seeds")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes per order")
    p.add_argument("--eval-seed", type=int, default=1000)
    p.add_argument("--decision-episodes", type=int, default=20,
                   help="casil-rollout episodes per order for CasIL's decision accuracy (0: skip)")
    p.add_argument("--seen-orders", nargs="+", default=["0123", "1032", "2301", "3120"])
    p.add_argument("--demos-per-order", type=int, default=5)
    p.add_argument("--report-only", action="store_true",
                   help="train and evaluate nothing: write the report from the cells already cached under --work "
                        "(a variant can then have fewer seeds than another; the tables say how many)")
    args = p.parse_args(argv)
    if set(args.seen_orders) & set(HELD_OUT):
        p.error(f"--seen-orders must not include the held-out orders {HELD_OUT}")

    cells, decisions = cached_cells(args) if args.report_only else run_all(args)
    report(cells, decisions, args, argv)


if __name__ == "__main__":
    main()
