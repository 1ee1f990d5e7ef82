"""Soak run: a long `lerobot-train` of CasIL and a long `lerobot-eval`, with the memory of each sampled throughout.

    .venv/bin/python benchmarks/soak_report.py                    # fetch, 50 demos, 5000 steps, 1000 eval episodes
    .venv/bin/python benchmarks/soak_report.py --env kitchen --steps 2000 --eval-episodes 50

It collects (once; reused) a state-only dataset of `--demos` expert demos (collection seed 0), trains CasIL with
`configs/policy/casil.json` through the real `lerobot-train` CLI for `--steps` steps, then evaluates the final
checkpoint with the real `lerobot-eval` for `--eval-episodes` episodes (batches of 10 envs). While each runs,
the resident memory (VmRSS of the process and its children, from /proc) is sampled every `--sample-s` seconds,
together with the training step reached (from lerobot-train's progress bar).

Memory growth is judged where start-up is over: training from 20 % of the steps to the end; evaluation over the
second half of the time lerobot-eval's env workers run (the first half holds their start-up and one-off
allocations such as the rendered episodes' frames), for the whole process tree and for the main process (the
policy) alone. A leak shows as a slope that does not level
off; allocator noise as a few MB either way. `--reuse-train` keeps the previous run's training (checkpoint
and samples) and redoes the evaluation only.

Writes `<out>/soak.json` (all samples) and `<out>/soak.md` (summary table, with the command and machine).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
from lerobot_casil.bench.runs import BIN, LOCAL_TRAIN_ARGS, REPO, add_run_arguments, cli_env, collected_dataset, fail, logger

TAG = "soak"
log = logger(TAG)
PROGRESS = re.compile(rb"(\d+)/(\d+) \[")


def memory_mb(pid: int) -> tuple[float, float, int]:
    """(RSS of `pid` and all its descendants, RSS of `pid` alone, number of processes), MB, from /proc.

    The tree's sum counts pages shared between processes (libraries) once per process, so it overstates the
    machine's use; it is what a leak in any of them would show up in."""
    children: dict[int, list[int]] = {}
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            text = status.read_text()
        except OSError:
            continue
        ppid = int(re.search(r"PPid:\s+(\d+)", text).group(1))
        children.setdefault(ppid, []).append(int(status.parent.name))
    total, main, count, todo = 0.0, 0.0, 0, [pid]
    while todo:
        p = todo.pop()
        try:
            m = re.search(r"VmRSS:\s+(\d+) kB", Path(f"/proc/{p}/status").read_text())
        except OSError:
            continue
        rss = int(m.group(1)) / 1024 if m else 0.0
        total, count = total + rss, count + 1
        main = rss if p == pid else main
        todo += children.get(p, [])
    return total, main, count


def last_step(log_path: Path) -> int | None:
    """The training step lerobot-train's progress bar shows last (None before the first step)."""
    with log_path.open("rb") as f:
        f.seek(max(0, log_path.stat().st_size - 4096))
        hits = PROGRESS.findall(f.read())
    return int(hits[-1][0]) if hits else None


def run_sampled(cmd: list[str], log_path: Path, sample_s: float, track_steps: bool) -> list[dict]:
    """Run `cmd` (output to `log_path`), sampling its memory; stop with the log's tail if it fails."""
    samples = []
    t0 = time.perf_counter()
    with log_path.open("wb") as f:
        proc = subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=f, stderr=subprocess.STDOUT)
        next_report = 60.0
        while proc.poll() is None:
            t = time.perf_counter() - t0
            tree, main, count = memory_mb(proc.pid)
            sample = {"t_s": round(t, 1), "rss_mb": round(tree, 1), "main_mb": round(main, 1), "processes": count}
            if track_steps:
                sample["step"] = last_step(log_path)
            samples.append(sample)
            if t >= next_report:
                log(f"  {t / 60:.1f} min, {sample['rss_mb']:.0f} MB" + (f", step {sample['step']}" if track_steps else ""))
                next_report += 60.0
            time.sleep(sample_s)
    if proc.returncode != 0:
        fail(TAG, proc.returncode, cmd, log_path)
    return samples


def growth(samples: list[dict], start: float, key: str, rss: str = "rss_mb") -> dict:
    """RSS (`rss`: the tree's or the main process's) from `start` (a value of `key`) to the end: the medians
    of the first and last 5 % of those samples, the peak, and the slope of a fitted line."""
    samples = [s for s in samples if s.get(key) is not None]
    xs = np.array([s[key] for s in samples], dtype=float)
    ys = np.array([s[rss] for s in samples])
    keep = xs >= start
    x, y = xs[keep], ys[keep]
    slope = float(np.polyfit(x, y, 1)[0]) if len(x) > 2 and np.ptp(x) > 0 else 0.0
    return {
        "from": float(x[0]),
        "to": float(x[-1]),
        "rss_start_mb": float(np.median(y[: max(1, len(y) // 20)])),
        "rss_end_mb": float(np.median(y[-max(1, len(y) // 20) :])),
        "rss_peak_mb": float(ys.max()),
        "slope_mb_per_unit": slope,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_arguments(p, "soak", steps=5000, eval_episodes=1000)
    p.add_argument("--sample-s", type=float, default=2.0)
    p.add_argument("--reuse-train", action="store_true", help="keep the previous run's training; evaluate again")
    args = p.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    data = collected_dataset(args.env, args.demos, args.work, log)
    run_dir = args.work / f"casil_{args.env}_{args.demos}_{args.steps}steps"
    previous = args.out / "soak.json"
    if args.reuse_train and previous.is_file() and (run_dir / "checkpoints" / "last").exists():
        old = json.loads(previous.read_text())
        train, train_s, losses = old["train_samples"], old["train_s"], old["losses"]
        log(f"reusing the training of {run_dir}")
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
        train_cmd = [
            str(BIN / "lerobot-train"), "--config_path=configs/policy/casil.json", f"--dataset.root={data}",
            f"--dataset.repo_id=local/casil_{args.env}_{args.demos}", f"--output_dir={run_dir}",
            f"--steps={args.steps}", f"--save_freq={args.steps}", f"--seed={args.seed}", "--log_freq=250",
            *LOCAL_TRAIN_ARGS,
        ]  # fmt: skip
        log(f"training CasIL for {args.steps} steps on {data}")
        t0 = time.perf_counter()
        train = run_sampled(train_cmd, args.work / "train.log", args.sample_s, track_steps=True)
        train_s = time.perf_counter() - t0
        losses = [float(v) for v in re.findall(r"step:\S+ .*? loss:([0-9.]+)", (args.work / "train.log").read_text())]

    eval_dir = args.work / "eval"
    shutil.rmtree(eval_dir, ignore_errors=True)
    eval_cmd = [
        str(BIN / "lerobot-eval"), f"--policy.path={run_dir / 'checkpoints/last/pretrained_model'}",
        f"--env.type=casil_{args.env}", f"--eval.n_episodes={args.eval_episodes}", "--eval.batch_size=10",
        "--policy.device=cpu", f"--output_dir={eval_dir}", f"--seed={args.seed}",
    ]  # fmt: skip
    log(f"evaluating {args.eval_episodes} episodes")
    t0 = time.perf_counter()
    evals = run_sampled(eval_cmd, args.work / "eval.log", args.sample_s, track_steps=False)
    eval_s = time.perf_counter() - t0
    overall = json.loads((eval_dir / "eval_info.json").read_text())["overall"]

    train_growth = growth(train, 0.2 * args.steps, "step")
    # Evaluation: the second half of the time lerobot-eval's env workers run (the first half holds their start-up
    # and the first rollouts' one-off allocations, e.g. the frames of the rendered episodes).
    running = [s for s in evals if s["processes"] > 1]
    half = (running[0]["t_s"] + running[-1]["t_s"]) / 2
    most = max(s["processes"] for s in running)
    eval_growth = growth(running, half, "t_s")
    eval_main = growth(running, half, "t_s", rss="main_mb")
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}"
    result = {
        "env": args.env, "demos": args.demos, "steps": args.steps, "eval_episodes": args.eval_episodes,
        "machine": machine, "train_s": train_s, "eval_s": eval_s,
        "losses": losses, "loss_first_logged": losses[0] if losses else None,
        "loss_last_logged": losses[-1] if losses else None,
        "success": overall["pc_success"] / 100.0, "avg_sum_reward": overall["avg_sum_reward"],
        "train_memory": train_growth, "eval_memory": eval_growth, "eval_main_memory": eval_main,
        "eval_processes": most, "train_samples": train, "eval_samples": evals,
    }  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "soak.json").write_text(json.dumps(result, indent=1))
    tg, eg, em = train_growth, eval_growth, eval_main
    cmd = "benchmarks/soak_report.py" + "".join(
        f" --{k.replace('_', '-')} {getattr(args, k)}"
        for k in ("env", "demos", "steps", "eval_episodes")
        if getattr(args, k) != p.get_default(k)
    )
    lines = [
        f"Soak run: CasIL (`configs/policy/casil.json`) on {args.env}, {args.demos} demos, {args.steps} training steps "
        f"through `lerobot-train` ({train_s / 60:.1f} min), then {args.eval_episodes} episodes of `lerobot-eval` "
        f"({eval_s / 60:.1f} min); resident memory of the process tree sampled every {args.sample_s:g} s. "
        f"{machine}. Made by `.venv/bin/python {cmd}`.",
        "",
        "| phase | measured over | RSS at start (MB) | RSS at end (MB) | peak (MB) | growth (MB) | fitted slope |",
        "|---|---|---|---|---|---|---|",
        f"| training | steps {tg['from']:.0f}-{tg['to']:.0f} | {tg['rss_start_mb']:.0f} | {tg['rss_end_mb']:.0f} | "
        f"{tg['rss_peak_mb']:.0f} | {tg['rss_end_mb'] - tg['rss_start_mb']:+.1f} | "
        f"{1000 * tg['slope_mb_per_unit']:+.2f} MB per 1000 steps |",
        f"| evaluation, all processes (policy + env workers, up to {most}) | {eg['from']:.0f}-{eg['to']:.0f} s | "
        f"{eg['rss_start_mb']:.0f} | {eg['rss_end_mb']:.0f} | {eg['rss_peak_mb']:.0f} | "
        f"{eg['rss_end_mb'] - eg['rss_start_mb']:+.1f} | {60 * eg['slope_mb_per_unit']:+.2f} MB per minute |",
        f"| evaluation, main process (the policy) | {em['from']:.0f}-{em['to']:.0f} s | {em['rss_start_mb']:.0f} | "
        f"{em['rss_end_mb']:.0f} | {em['rss_peak_mb']:.0f} | {em['rss_end_mb'] - em['rss_start_mb']:+.1f} | "
        f"{60 * em['slope_mb_per_unit']:+.2f} MB per minute |",
        "",
        f"Training loss (logged every 250 steps): {result['loss_first_logged']} -> {result['loss_last_logged']}. "
        f"Evaluation: {overall['pc_success']:.1f} % success, mean sum of rewards {overall['avg_sum_reward']:.2f} over "
        f"{overall['n_episodes']} episodes.",
    ]
    (args.out / "soak.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
