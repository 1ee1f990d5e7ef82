"""Multi-process training: CasIL trained by 2 processes (LeRobot's accelerate path) vs 1, same effective batch.

    .venv/bin/python benchmarks/multiprocess_report.py                 # fetch, 50 demos, 1500 steps, 50 eval episodes
    .venv/bin/python benchmarks/multiprocess_report.py --steps 500 --eval-episodes 20

Both runs train `configs/policy/casil.json` with the real `lerobot-train` on the same dataset (collected once,
seed 0) for the same number of optimizer steps and the same effective batch (32): one process at batch 32, and
`accelerate launch --multi_gpu --num_processes 2 lerobot-train --batch_size 16` (two processes of 16 each,
gradients averaged by DistributedDataParallel; on a machine without GPUs, `--policy.device=cpu` makes
LeRobot's Accelerator run them on the CPU over gloo). Note `accelerate launch --cpu --num_processes 2` starts
*one* process: accelerate's `--cpu` uses its single-process launcher. Each final checkpoint is evaluated with
`lerobot-eval` on the same episodes. The two runs see different samples per step (each rank gets its own
shard), so they are equal in expectation, not bit for bit.

Writes `<out>/multiprocess.json` and `<out>/multiprocess.md`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import time
from pathlib import Path

from lerobot_casil.bench.runs import BIN, LOCAL_TRAIN_ARGS, add_run_arguments, collected_dataset, evaluate, logger, run_cli

TAG = "multiprocess"
log = logger(TAG)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_arguments(p, "multiprocess", steps=1500, eval_episodes=50)
    p.add_argument("--render", action="store_true", help="only re-draw <out>/multiprocess.md from its JSON")
    args = p.parse_args(argv)
    if args.render:
        render(json.loads((args.out / "multiprocess.json").read_text()), args.out)
        return
    args.work.mkdir(parents=True, exist_ok=True)
    data = collected_dataset(args.env, args.demos, args.work, log)
    common = [
        "--config_path=configs/policy/casil.json", f"--dataset.root={data}",
        f"--dataset.repo_id=local/casil_{args.env}_{args.demos}", f"--steps={args.steps}", f"--save_freq={args.steps}",
        f"--seed={args.seed}", f"--log_freq={max(1, args.steps // 10)}", *LOCAL_TRAIN_ARGS,
    ]  # fmt: skip
    launchers = {
        "1 process, batch 32": ([str(BIN / "lerobot-train")], 32),
        "2 processes, batch 16 each": (
            [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
             "--mixed_precision", "no", "--dynamo_backend", "no", str(BIN / "lerobot-train")],
            16,
        ),
    }  # fmt: skip
    rows = []
    for name, (launcher, batch) in launchers.items():
        slug = re.sub(r"\W+", "_", name).strip("_")
        run_dir = args.work / slug
        shutil.rmtree(run_dir, ignore_errors=True)
        log(f"{name}: training {args.steps} steps")
        t0 = time.perf_counter()
        text = run_cli(
            [*launcher, *common, f"--batch_size={batch}", f"--output_dir={run_dir}"], args.work / f"{slug}.train.log", TAG
        )
        train_s = time.perf_counter() - t0
        effective = re.search(r"Effective batch size: (\d+) x (\d+) = (\d+)", text)
        losses = [(m[0], float(m[1])) for m in re.findall(r"step:(\S+) .*? loss:([0-9.]+)", text)]
        log(f"{name}: evaluating {args.eval_episodes} episodes")
        ckpt = run_dir / "checkpoints" / "last" / "pretrained_model"
        overall = evaluate(ckpt, args.env, args.eval_episodes, args.seed, args.work / f"{slug}_eval", TAG)
        rows.append({
            "launch": name, "processes": int(effective[2]), "effective_batch": int(effective[3]),
            "train_s": train_s, "samples_per_s": args.steps * int(effective[3]) / train_s,
            "losses": losses, "success": overall["pc_success"] / 100.0, "eval_episodes": overall["n_episodes"],
        })  # fmt: skip
        log(f"{name}: loss {losses[0][1]} -> {losses[-1][1]}, success {overall['pc_success']:.1f} %")

    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}"
    result = {"env": args.env, "demos": args.demos, "steps": args.steps, "eval_episodes": args.eval_episodes,
              "seed": args.seed, "log_freq": max(1, args.steps // 10), "machine": machine, "rows": rows}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "multiprocess.json").write_text(json.dumps(result, indent=1))
    render(result, args.out)


def render(result: dict, out: Path) -> None:
    """`multiprocess.md` from the JSON (also `--render`: re-draw the table without re-running)."""
    rows = result["rows"]
    steps = [str(result["log_freq"] * (i + 1)) for i in range(len(rows[0]["losses"]))]
    lines = [
        f"CasIL on {result['env']} ({result['demos']} demos), {result['steps']} optimizer steps at an effective batch "
        f"of 32 through `lerobot-train`, 1 process vs 2 (accelerate, DistributedDataParallel on the CPU); "
        f"`lerobot-eval` on {result['eval_episodes']} episodes (seeds from {result['seed']}). {result['machine']}. "
        f"Made by `.venv/bin/python benchmarks/multiprocess_report.py --env {result['env']} --demos {result['demos']} "
        f"--steps {result['steps']} --eval-episodes {result['eval_episodes']}`.",
        "",
        "| launch | processes x batch | training loss at steps " + ", ".join(steps) + " | success | train time | samples/s |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        curve = ", ".join(f"{v:.3f}" for _, v in r["losses"])
        lines.append(f"| {r['launch']} | {r['processes']} x {r['effective_batch'] // r['processes']} | {curve} | "
                     f"{100 * r['success']:.1f} % | {r['train_s'] / 60:.1f} min | {r['samples_per_s']:.0f} |")  # fmt: skip
    (out / "multiprocess.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
