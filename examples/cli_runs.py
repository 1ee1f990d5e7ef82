"""Shared by the report scripts under examples/: LeRobot's CLIs run in subprocesses, offline, on datasets made once.

Not a public API; the scripts import it as a sibling module (`python examples/<script>.py` puts examples/ on
the path).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
# What every local training run here passes: CPU, nothing uploaded, no dataloader workers (they cost a 30 s
# start on 2 cores), no evaluation inside training, no wandb.
LOCAL_TRAIN_ARGS = ["--policy.device=cpu", "--policy.push_to_hub=false", "--num_workers=0", "--env_eval_freq=0",
                    "--wandb.enable=false"]  # fmt: skip


def logger(tag: str):
    def log(msg: str) -> None:
        print(f"[{tag}] {time.strftime('%H:%M:%S')} {msg}", flush=True)

    return log


def cli_env() -> dict:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def fail(tag: str, returncode: int, cmd: list[str], log_path: Path) -> None:
    tail = log_path.read_text(errors="replace")[-3000:]
    raise SystemExit(f"[{tag}] failed ({returncode}): {' '.join(cmd)}\n--- {log_path} ---\n{tail}")


def run_cli(cmd: list[str], log_path: Path, tag: str) -> str:
    """Run a CLI with its (long) output in `log_path`; return that output, or stop with its tail on failure."""
    with log_path.open("w") as f:
        proc = subprocess.run(cmd, cwd=REPO, env=cli_env(), stdout=f, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        fail(tag, proc.returncode, cmd, log_path)
    return log_path.read_text(errors="replace")


def collected_dataset(env: str, demos: int, work: Path, log) -> Path:
    """`work/data/<env>_<demos>`: `demos` state-only expert demos (collection seed 0), collected once."""
    from lerobot_casil.collect import collect

    root = work / "data" / f"{env}_{demos}"
    if not (root / "meta" / "info.json").is_file():
        shutil.rmtree(root, ignore_errors=True)
        log(f"collecting {demos} {env} demos into {root}")
        collect(env, demos, root, f"local/casil_{env}_{demos}", seed=0, progress=False)
    return root


def evaluate(ckpt: Path, env: str, episodes: int, seed: int, out: Path, tag: str) -> dict:
    """`lerobot-eval` of a checkpoint (batches of up to 10 envs); its `overall` metrics."""
    shutil.rmtree(out, ignore_errors=True)
    run_cli([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", f"--env.type=casil_{env}",
             f"--eval.n_episodes={episodes}", f"--eval.batch_size={min(10, episodes)}", "--policy.device=cpu",
             f"--output_dir={out}", f"--seed={seed}"], out.with_name(out.name + ".log"), tag)  # fmt: skip
    return json.loads((out / "eval_info.json").read_text())["overall"]


def add_run_arguments(p, name: str, steps: int, eval_episodes: int) -> None:
    """The options every report's training + evaluation run takes; `name` picks outputs/<name>, results/<name>."""
    p.add_argument("--env", default="fetch", choices=["fetch", "kitchen", "maze"])
    p.add_argument("--demos", type=int, default=50)
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--eval-episodes", type=int, default=eval_episodes)
    p.add_argument("--seed", type=int, default=1000, help="training seed and first evaluation seed")
    p.add_argument("--work", type=Path, default=Path("outputs") / name)
    p.add_argument("--out", type=Path, default=Path("results") / name)
