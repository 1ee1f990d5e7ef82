"""How CasIL's skills end: run-time ending rules compared on one checkpoint per env.

    .venv/bin/python benchmarks/termination_report.py                        # fetch (perturbed), kitchen, maze
    .venv/bin/python benchmarks/termination_report.py --envs fetch --variants fraction=0 fraction=0.1 --eval-episodes 20
    .venv/bin/python benchmarks/termination_report.py --method casil_state_end --variants fraction=0 recognise

Per env: one CasIL benchmark cell (`benchmarks/benchmark.py --methods casil --keep-checkpoints`, 50 demos; fetch
evaluated under the benchmark's perturbation, where unperturbed success saturates), then `lerobot-eval` of its
checkpoint once per variant (`fraction=F`: `--policy.termination_fraction=F`; `threshold=T`:
`--policy.termination_threshold=T` with no fraction; `stall=P`: `--policy.stall_patience=P`; `recognise`:
`--policy.recognise_when_lost=true`; `default`: the checkpoint's own settings), on the
same evaluation seeds, so the comparison is paired (`--train-seeds N`: the same for the cells of training seeds
1000 .. 1000 + N - 1, reported as mean +- std over them). `--method` picks the benchmark method whose checkpoint is
evaluated (`casil`, `casil_state_end`, whose steps-left head reads the state, or any other CasIL method of the
benchmark).
Which envs choose the default and which only test it is the caller's split (`--tuning-envs`): the table marks
them. Every evaluation is cached under `--work`, so an interrupted report resumes.
Writes `<out>/results.json` and `<out>/results.md`.
"""

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from lerobot_casil.bench.benchmark import METHODS, run_name
from lerobot_casil.bench.benchmark import main as benchmark
from lerobot_casil.bench.runs import EVAL_PERTURBATION, eval_env_args, evaluate

ENVS = ["fetch", "kitchen", "maze"]
PERTURBED = {"fetch"}  # unperturbed fetch is saturated by BC


def checkpoint(env: str, seed: int, args) -> Path:
    """The env's CasIL cell of training seed `seed` (trained once, cached by the benchmark; the benchmark's
    seeds are 1000, 1001, ..., so this also makes the cells of the seeds before it), and its kept checkpoint."""
    cell_args = ["--methods", args.method, "--envs", env, "--demos", str(args.demos), "--seeds", str(seed - 999),
                 "--steps", str(args.steps[env]), "--eval-episodes", str(args.eval_episodes), "--eval-seed",
                 str(args.eval_seed), "--keep-checkpoints", "--work", str(args.work),
                 "--out", str(args.work / "cells_out" / env), *(["--perturb"] if env in PERTURBED else [])]  # fmt: skip
    benchmark(cell_args)
    ns = argparse.Namespace(steps=args.steps[env], eval_episodes=args.eval_episodes, observations="state",
                            perturb=env in PERTURBED, image_size=None, option_gail_env_steps=0,
                            curve_every=0)
    ckpt = args.work / "runs" / run_name(args.method, env, args.demos, seed, ns) / "checkpoints/last/pretrained_model"
    if not (ckpt / "config.json").is_file():
        raise SystemExit(f"termination_report: {ckpt} is missing: the cell in {args.work / 'cells'} was made "
                         "without --keep-checkpoints; delete that cell file to retrain it.")
    return ckpt


def overrides(variant: str) -> list[str]:
    """`default`, `fraction=F`, `threshold=T`, `stall=P` or `recognise` as lerobot-eval policy options."""
    if variant == "default":
        return []
    if variant == "recognise":
        return ["--policy.recognise_when_lost=true"]
    kind, _, value = variant.partition("=")
    if kind == "fraction":
        return [f"--policy.termination_fraction={float(value)}"]
    if kind == "threshold":
        return [f"--policy.termination_threshold={float(value)}", "--policy.termination_fraction=0"]
    if kind == "stall":
        return [f"--policy.stall_patience={float(value)}"]
    raise SystemExit(f"termination_report: variant {variant!r} is none of default, fraction=F, threshold=T, stall=P, "
                     "recognise")


def scored(env: str, variant: str, seed: int, ckpt: Path, args) -> dict:
    name = f"{env}__{variant.replace('=', '')}"
    if args.method != "casil":
        name = f"{args.method}__{name}"
    if seed != 1000:  # seed 1000's files keep the names they had before there were more seeds
        name = f"{name}__seed{seed}"
    path = args.work / "termination" / f"{name}.json"
    if path.is_file():
        return json.loads(path.read_text())
    overall = evaluate(ckpt, env, args.eval_episodes, args.eval_seed, args.work / "termination" / name,
                       "termination", [*eval_env_args(None, env in PERTURBED), *overrides(variant)])  # fmt: skip
    row = {"env": env, "variant": variant, "seed": seed, "success": overall["pc_success"] / 100.0,
           "sum_reward": overall["avg_sum_reward"], "episodes": overall["n_episodes"]}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(row))
    os.replace(tmp, path)
    return row


def markdown(rows: list[dict], args) -> str:
    lines = [
        "# Ending a skill: run-time ending rules on the same checkpoints of each env",
        "",
        f"Command: `{' '.join(['.venv/bin/python', 'benchmarks/termination_report.py', *sys.argv[1:]])}`",
        "",
        f"{args.method}, {args.demos} demos, {args.train_seeds} training seed(s) (mean +- std over them, each "
        f"checkpoint evaluated once per variant), {args.eval_episodes} evaluation episodes (seeds "
        f"{args.eval_seed}+), steps {args.steps}; fetch under the benchmark's perturbation {EVAL_PERTURBATION}. "
        "Kitchen and maze: success (mean subtasks of 4); fetch: success.",
        "",
        "| env | role | " + " | ".join(v.replace("=", " ") for v in args.variants) + " |",
        "|---|---|" + "---|" * len(args.variants),
    ]
    for env in args.envs:
        cells = []
        for v in args.variants:
            rs = [r for r in rows if r["env"] == env and r["variant"] == v]
            success = 100 * np.array([r["success"] for r in rs])
            sub = "" if env == "fetch" else f" ({np.mean([r['sum_reward'] for r in rs]):.2f})"
            spread = f" +- {success.std():.1f}" if len(rs) > 1 else ""
            cells.append(f"{success.mean():.0f}{spread} %{sub}")
        role = "tuning" if env in args.tuning_envs else "test"
        lines.append(f"| {env} | {role} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", choices=ENVS, default=ENVS)
    p.add_argument("--tuning-envs", nargs="*", default=["fetch", "kitchen"],
                   help="envs the default is chosen on (the rest are reported as test envs)")
    p.add_argument("--variants", nargs="+", default=["fraction=0", "fraction=0.05", "fraction=0.1", "fraction=0.2",
                                                      "threshold=3"],
                   help="default (the checkpoint's settings), fraction=F (termination_fraction F, threshold 0.5), "
                        "threshold=T (fraction 0), stall=P (stall_patience P) or recognise (recognise_when_lost)")
    p.add_argument("--method", default="casil", choices=[m for m in METHODS if m.startswith("casil")],
                   help="the benchmark method whose checkpoint is evaluated (casil_window_pos: this version's "
                        "default settings, under a name that cells made before it do not share)")
    p.add_argument("--demos", type=int, default=50)
    p.add_argument("--steps", nargs="+", default=["fetch=1500", "kitchen=3000", "maze=1500"],
                   help="training steps per env, as env=steps")
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--train-seeds", type=int, default=1,
                   help="checkpoints per env: the cells of training seeds 1000, 1001, ... (each evaluated paired)")
    p.add_argument("--eval-seed", type=int, default=1000)
    p.add_argument("--work", type=Path, default=Path("outputs/termination"))
    p.add_argument("--out", type=Path, default=Path("results/termination"))
    args = p.parse_args(argv)
    args.steps = {k: int(v) for k, v in (s.split("=") for s in args.steps)}
    rows = []
    for env in args.envs:
        for seed in range(1000, 1000 + args.train_seeds):
            ckpt = checkpoint(env, seed, args)
            rows += [{**scored(env, v, seed, ckpt, args), "seed": seed} for v in args.variants]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"rows": rows, "steps": args.steps, "demos": args.demos,
                                                       "eval_episodes": args.eval_episodes,
                                                       "tuning_envs": args.tuning_envs}, indent=2))
    (args.out / "results.md").write_text(markdown(rows, args))
    print((args.out / "results.md").read_text())


if __name__ == "__main__":
    main()
