"""Benchmark-env report: how well each scripted expert does, and how fast demonstrations are collected.

    .venv/bin/python benchmarks/expert_report.py [--envs fetch kitchen maze] [--seeds 50] [--bc-steps 1500]
        [--out results/experts]

For every env it rolls the expert out from `--seeds` evaluation seeds (1000, 1001, ... as `lerobot-eval`
uses, disjoint from the demo seeds of `casil-collect`), once unperturbed and once under the env's evaluation
perturbation (action noise 0.1 and random pushes with probability 0.02 per step), and times `casil-collect`
with and without images. With `--bc-steps N` it also collects 50 demos, trains the flat BC baseline for N
steps with `lerobot-train` (configs/policy/bc.json) and scores it with `lerobot-eval` on the same seeds: the
headroom a method has above plain BC. Writes <out>/experts.json and <out>/experts.md.
"""

import argparse
import collections
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lerobot_casil.bench.collect import ENVS, collect, rollout_expert
from lerobot_casil.bench.runs import EVAL_PERTURBATION

EVAL_SEED = 1000  # lerobot-eval's default start seed
REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PERTURBED = EVAL_PERTURBATION


def expert_success(env_name: str, seeds: int, perturb: dict) -> dict:
    spec = ENVS[env_name](False, 96, 0.0, 0)
    env, expert = spec.make_env(), spec.make_expert()
    for key, value in perturb.items():
        setattr(env, key, value)
    results, unfinished = [], collections.Counter()
    for i in range(seeds):
        results.append(rollout_expert(env, expert, EVAL_SEED + i))
        unfinished.update(getattr(env, "unfinished_subtasks", []))  # envs that name their subtasks
    env.close()
    return {
        "success_rate": float(np.mean([ok for _, _, ok in results])),
        "mean_length": float(np.mean([len(frames) for frames, _, _ in results])),
        "unfinished_subtasks": dict(unfinished),
    }


def collection_speed(env_name: str, episodes: int, images: bool) -> float:
    """Episodes per minute of `casil-collect` (successful episodes kept, dataset written and finalised)."""
    tmp = Path(tempfile.mkdtemp(prefix="casil_speed_"))
    try:
        t0 = time.perf_counter()
        collect(env_name, episodes, tmp / "ds", f"local/speed_{env_name}", seed=7, images=images, progress=False)
        return episodes / ((time.perf_counter() - t0) / 60)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def quick_bc_success(env_name: str, steps: int, seeds: int, work: Path) -> float:
    """Collect 50 demos, train BC for `steps` with lerobot-train, evaluate `seeds` episodes with lerobot-eval."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    data, train, evaluation = work / env_name / "data", work / env_name / "bc", work / env_name / "eval"
    shutil.rmtree(work / env_name, ignore_errors=True)
    collect(env_name, 50, data, f"local/casil_{env_name}", seed=0, progress=False)
    subprocess.run(
        [str(BIN / "lerobot-train"), f"--config_path={REPO / 'configs/policy/bc.json'}", f"--output_dir={train}",
         f"--dataset.root={data}", f"--dataset.repo_id=local/casil_{env_name}", f"--steps={steps}",
         f"--save_freq={steps}"],
        check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    subprocess.run(
        [str(BIN / "lerobot-eval"), f"--policy.path={train / 'checkpoints/last/pretrained_model'}",
         f"--env.type=casil_{env_name}", f"--eval.n_episodes={seeds}", "--eval.batch_size=10",
         "--policy.device=cpu", f"--output_dir={evaluation}"],
        check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    return json.loads((evaluation / "eval_info.json").read_text())["overall"]["pc_success"] / 100.0


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=sorted(ENVS), choices=sorted(ENVS))
    p.add_argument("--seeds", type=int, default=50)
    p.add_argument("--speed-episodes", type=int, default=10, help="episodes per collection-speed measurement")
    p.add_argument("--bc-steps", type=int, default=0, help="also train and score a quick BC (0: skip)")
    p.add_argument("--work", type=Path, default=Path("outputs/expert_report"), help="data and runs of --bc-steps")
    p.add_argument("--out", type=Path, default=Path("results/experts"))
    args = p.parse_args()
    rows = []
    for name in args.envs:
        print(f"[expert_report] {name}: {args.seeds} seeds, unperturbed and perturbed; collection speed", flush=True)
        clean = expert_success(name, args.seeds, {})
        noisy = expert_success(name, args.seeds, PERTURBED)
        rows.append(
            {
                "env": name,
                "seeds": args.seeds,
                "success_rate": clean["success_rate"],
                "mean_length": clean["mean_length"],
                "perturbed_success_rate": noisy["success_rate"],
                "perturbed_mean_length": noisy["mean_length"],
                "unfinished_subtasks": clean["unfinished_subtasks"],
                "episodes_per_min_state": collection_speed(name, args.speed_episodes, images=False),
                "episodes_per_min_images": collection_speed(name, args.speed_episodes, images=True),
            }
        )
        if args.bc_steps > 0:
            print(f"[expert_report] {name}: quick BC, {args.bc_steps} steps on 50 demos", flush=True)
            rows[-1]["bc_success_rate"] = quick_bc_success(name, args.bc_steps, args.seeds, args.work)
        print(f"[expert_report] {rows[-1]}", flush=True)
    machine = f"{platform.machine()}, {platform.processor() or 'cpu'}, python {platform.python_version()}"
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"seeds": args.seeds, "first_seed": EVAL_SEED, "perturbation": PERTURBED, "bc_steps": args.bc_steps,
            "machine": machine}
    (args.out / "experts.json").write_text(json.dumps({**meta, "rows": rows}, indent=2))
    lines = [
        f"Scripted experts over {args.seeds} evaluation seeds (from {EVAL_SEED}); perturbed = action noise "
        f"{PERTURBED['action_noise']} + push probability {PERTURBED['push_prob']}; collection speed over "
        f"{args.speed_episodes} episodes (96x96 images); "
        + (f"quick BC = {args.bc_steps} training steps on 50 demos. " if args.bc_steps else "quick BC not run. ")
        + f"Made by `benchmarks/expert_report.py` on {machine}.",
        "",
        "| env | expert success | mean length | success, perturbed | length, perturbed | episodes/min (state) "
        "| episodes/min (images) | quick BC success |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {100 * r['success_rate']:.1f} % | {r['mean_length']:.1f} | "
            f"{100 * r['perturbed_success_rate']:.1f} % | {r['perturbed_mean_length']:.1f} | "
            f"{r['episodes_per_min_state']:.0f} | {r['episodes_per_min_images']:.0f} | "
            + (f"{100 * r['bc_success_rate']:.1f} % |" if "bc_success_rate" in r else "not run |")
        )
    for r in rows:
        if r["unfinished_subtasks"]:
            lines.append(f"\n{r['env']}: subtasks left unfinished in failed unperturbed episodes: "
                         f"{r['unfinished_subtasks']}")
    (args.out / "experts.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
