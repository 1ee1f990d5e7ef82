"""Multi-process training: CasIL trained by 2 processes (LeRobot's accelerate path) vs 1, same effective batch.

    .venv/bin/python examples/multiprocess_report.py                 # fetch, 50 demos, 1500 steps, 50 eval episodes
    .venv/bin/python examples/multiprocess_report.py --steps 500 --eval-episodes 20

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
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def log(msg: str) -> None:
    print(f"[multiprocess] {time.strftime('%H:%M:%S')} {msg}", flush=True)


def run(cmd: list[str], log_path: Path) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with log_path.open("w") as f:
        proc = subprocess.run(cmd, cwd=REPO, env=env, stdout=f, stderr=subprocess.STDOUT)
    text = log_path.read_text(errors="replace")
    if proc.returncode != 0:
        raise SystemExit(f"[multiprocess] failed ({proc.returncode}): {' '.join(cmd)}\n--- {log_path} ---\n{text[-3000:]}")
    return text


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="fetch", choices=["fetch", "kitchen", "maze"])
    p.add_argument("--demos", type=int, default=50)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--work", type=Path, default=Path("outputs/multiprocess"))
    p.add_argument("--out", type=Path, default=Path("results/multiprocess"))
    p.add_argument("--render", action="store_true", help="only re-draw <out>/multiprocess.md from its JSON")
    args = p.parse_args(argv)
    if args.render:
        render(json.loads((args.out / "multiprocess.json").read_text()), args.out)
        return
    from lerobot_casil.collect import collect

    args.work.mkdir(parents=True, exist_ok=True)
    data = args.work / "data" / f"{args.env}_{args.demos}"
    if not (data / "meta" / "info.json").is_file():
        shutil.rmtree(data, ignore_errors=True)
        log(f"collecting {args.demos} {args.env} demos into {data}")
        collect(args.env, args.demos, data, f"local/casil_{args.env}_{args.demos}", seed=0, progress=False)
    common = [
        "--config_path=configs/policy/casil.json", f"--dataset.root={data}",
        f"--dataset.repo_id=local/casil_{args.env}_{args.demos}", f"--steps={args.steps}", f"--save_freq={args.steps}",
        f"--seed={args.seed}", "--policy.device=cpu", "--policy.push_to_hub=false", "--num_workers=0",
        "--env_eval_freq=0", "--wandb.enable=false", f"--log_freq={max(1, args.steps // 10)}",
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
        text = run([*launcher, *common, f"--batch_size={batch}", f"--output_dir={run_dir}"], args.work / f"{slug}.train.log")
        train_s = time.perf_counter() - t0
        effective = re.search(r"Effective batch size: (\d+) x (\d+) = (\d+)", text)
        losses = [(m[0], float(m[1])) for m in re.findall(r"step:(\S+) .*? loss:([0-9.]+)", text)]
        eval_dir = args.work / f"{slug}_eval"
        shutil.rmtree(eval_dir, ignore_errors=True)
        log(f"{name}: evaluating {args.eval_episodes} episodes")
        run([str(BIN / "lerobot-eval"), f"--policy.path={run_dir / 'checkpoints/last/pretrained_model'}",
             f"--env.type=casil_{args.env}", f"--eval.n_episodes={args.eval_episodes}",
             f"--eval.batch_size={min(10, args.eval_episodes)}", "--policy.device=cpu", f"--output_dir={eval_dir}",
             f"--seed={args.seed}"], args.work / f"{slug}.eval.log")  # fmt: skip
        overall = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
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
        f"Made by `.venv/bin/python examples/multiprocess_report.py --env {result['env']} --demos {result['demos']} "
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
