"""Shared by the benchmark scripts under benchmarks/: LeRobot's CLIs run in subprocesses, offline, on datasets made once.

Part of the benchmark harness, not of the method: paths are relative to the repository checkout (`REPO`), where
the configs under `configs/` live.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
# What every local training run here passes: CPU, nothing uploaded, no dataloader workers (they cost a 30 s
# start on 2 cores), no evaluation inside training, no wandb.
LOCAL_TRAIN_ARGS = ["--policy.device=cpu", "--policy.push_to_hub=false", "--num_workers=0", "--env_eval_freq=0",
                    "--wandb.enable=false"]  # fmt: skip
# The evaluation perturbation the reports use where unperturbed success saturates (fetch): Gaussian action noise
# of this std on every step and a random push with this probability per step (see `_CasILEnvConfig`).
EVAL_PERTURBATION = {"action_noise": 0.1, "push_prob": 0.02}


def logger(tag: str):
    def log(msg: str) -> None:
        print(f"[{tag}] {time.strftime('%H:%M:%S')} {msg}", flush=True)

    return log


def quiet_library_output(log) -> None:
    """Keep this process's console to the job's own progress: no `datasets` "Map" bar per episode, no notice
    about gymnasium-robotics' Adroit envs, and LeRobot's torchcodec traceback (FFmpeg libraries missing, so it
    decodes video with pyav) said once, briefly."""
    import datasets

    datasets.disable_progress_bars()
    try:  # gymnasium-robotics prints a notice about its Adroit envs (not used here) when it is imported
        from farama_notifications import notifications

        notifications.pop("gymnasium_robotics", None)
    except ImportError:
        pass

    class _Torchcodec(logging.Filter):
        said = False

        def filter(self, record: logging.LogRecord) -> bool:
            if "torchcodec" not in record.getMessage():
                return True
            if not _Torchcodec.said:
                log("note: torchcodec cannot load FFmpeg here, so LeRobot decodes video with pyav (state-only data "
                    "has no video; the subprocess logs keep the full message)")
                _Torchcodec.said = True
            return False

    logging.getLogger("lerobot.utils.import_utils").addFilter(_Torchcodec())


def cli_env() -> dict:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def fail(tag: str, returncode: int, cmd: list[str], log_path: Path) -> None:
    tail = log_path.read_text(errors="replace")[-3000:]
    raise SystemExit(f"[{tag}] failed ({returncode}): {' '.join(cmd)}\n--- {log_path} ---\n{tail}")


# LeRobot's tqdm bars: "Training:  40%|####  | 600/1500 [01:00<01:30, 9.9step/s]" (lerobot-train) and
# "Stepping through eval batches:  20%|...| 1/5 [00:30<02:00, ...]" (lerobot-eval).
PROGRESS_BAR = re.compile(r"(Training|Stepping through eval batches):\s*\d+%\|[^|]*\|\s*(\d+)/(\d+) \[([^<\]]*)<([^,\]]*)")
TRAIN_LOSS = re.compile(r"\bstep:\S+ .*\bloss:(-?[0-9.]+)")  # lerobot-train's log line every log_freq steps


def run_cli(cmd: list[str], log_path: Path, tag: str, progress_every_s: float = 30.0, stats: dict | None = None) -> str:
    """Run a CLI with its (long) output in `log_path`; return that output, or stop with its tail on failure.

    While it runs, one console line every `progress_every_s` seconds (and at the end) relays its progress bar:
    steps or evaluation batches done, elapsed time, ETA and, for training, the last logged loss. `stats`, when
    given, gets the subprocess's peak resident memory (``peak_rss_mb``, from the kernel's accounting of that
    one child)."""
    log = logger(tag)
    what = {"Training": "training step", "Stepping through eval batches": "eval batch"}
    last_print, last_done, loss = time.monotonic(), None, None
    with log_path.open("w") as f:
        # Text mode splits on "\r" too, so every tqdm update arrives as its own line.
        proc = subprocess.Popen(cmd, cwd=REPO, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, errors="replace")
        for line in proc.stdout:
            logged = TRAIN_LOSS.search(line)  # a log line can follow a bar update on the same line
            if logged:
                loss = logged.group(1)
            bar = PROGRESS_BAR.search(line)
            if bar is None or logged:
                f.write(line)
            if bar is None:
                continue
            done, total = int(bar.group(2)), int(bar.group(3))
            now = time.monotonic()
            if done != last_done and (now - last_print >= progress_every_s or done == total):
                extra = f", loss {loss}" if loss and bar.group(1) == "Training" else ""
                log(f"  {what[bar.group(1)]} {done}/{total}, {bar.group(4)} elapsed, ETA {bar.group(5)}{extra}")
                if not logged:
                    f.write(line)
                last_print, last_done = now, done
        # wait4 rather than wait: it also returns the rusage of this child alone (its own peak RSS).
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = returncode = os.waitstatus_to_exitcode(status)
    if stats is not None:
        stats["peak_rss_mb"] = usage.ru_maxrss / 1024  # Linux reports kilobytes
    if returncode != 0:
        fail(tag, returncode, cmd, log_path)
    return log_path.read_text(errors="replace")


def collected_dataset(env: str, demos: int, work: Path, log, camera_size: int | None = None) -> Path:
    """`demos` expert demos (collection seed 0), collected once: `work/data/<env>_<demos>`, state only, or with
    `camera_size`, `work/data/<env>_<demos>_camera<size>`: what `lerobot-record` writes, the camera as an MP4
    video feature and only the robot's own state (no `observation.environment_state`)."""
    from lerobot_casil.bench.collect import collect

    name = f"{env}_{demos}" if camera_size is None else f"{env}_{demos}_camera{camera_size}"
    root = work / "data" / name
    if not (root / "meta" / "info.json").is_file():
        shutil.rmtree(root, ignore_errors=True)
        log(f"collecting {demos} {env} demos into {root}")
        camera = {} if camera_size is None else dict(images=True, image_size=camera_size, videos=True,
                                                     robot_state_only=True)  # fmt: skip
        collect(env, demos, root, f"local/casil_{name}", seed=0, progress=False, **camera)
    return root


def eval_env_args(camera_size: int | None = None, perturbed: bool = False) -> list[str]:
    """`lerobot-eval --env.*` options matching a `collected_dataset` and, optionally, `EVAL_PERTURBATION`."""
    args = [] if camera_size is None else ["--env.obs_type=pixels_robot_state", f"--env.image_size={camera_size}"]
    return args + ([f"--env.{k}={v}" for k, v in EVAL_PERTURBATION.items()] if perturbed else [])


def evaluate(ckpt: Path, env: str, episodes: int, seed: int, out: Path, tag: str, env_args: list[str] = (),
             videos: bool = True) -> dict:
    """`lerobot-eval` of a checkpoint; its `overall` metrics. `env_args`: extra ``--env.*`` (see
    `eval_env_args`) or ``--policy.*`` options.

    With `videos` (LeRobot's way) the episodes run in batches of up to 10 envs in subprocesses and the first 10
    are rendered to MP4. Without, all episodes run as one batch in this process with nothing rendered: on the
    CPU, MuJoCo's software renderer costs more than the simulation and the policy together. lerobot-eval renders unless it records, so this path turns `--eval.recording` on (a small
    state-only dataset, deleted afterwards; LeRobot's recording supports a single batch only). Same episodes,
    same seeds, same metrics."""
    shutil.rmtree(out, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    batching = ([f"--eval.batch_size={min(10, episodes)}"] if videos else
                [f"--eval.batch_size={episodes}", "--eval.use_async_envs=false", "--eval.recording=true"])
    run_cli([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", f"--env.type=casil_{env}", *env_args,
             f"--eval.n_episodes={episodes}", *batching, "--policy.device=cpu",
             f"--output_dir={out}", f"--seed={seed}"], out.with_name(out.name + ".log"), tag)  # fmt: skip
    shutil.rmtree(out / "recordings", ignore_errors=True)
    return json.loads((out / "eval_info.json").read_text())["overall"]


# lerobot-train's log line every log_freq steps: "... updt_s:0.050 data_s:0.137 smp/s:171" (window averages).
TRAIN_RATES = re.compile(r"\bupdt_s:([0-9.]+) data_s:([0-9.]+) smp/s:([0-9.]+)")


def training_rates(train_log: str) -> dict:
    """Median samples/s and data share of a step over lerobot-train's log lines, the first one (which holds
    start-up and any compilation) left out; empty when the run logged fewer than two lines."""
    rows = [tuple(map(float, m.groups())) for m in TRAIN_RATES.finditer(train_log)][1:]
    if not rows:
        return {}
    update, data, samples = (np.median(col) for col in zip(*rows, strict=True))
    return {"samples_per_s": float(samples), "data_share": float(data / (update + data))}


def add_run_arguments(p, name: str, steps: int, eval_episodes: int) -> None:
    """The options every report's training + evaluation run takes; `name` picks outputs/<name>, results/<name>."""
    p.add_argument("--env", default="fetch", choices=["fetch", "kitchen", "maze"])
    p.add_argument("--demos", type=int, default=50)
    p.add_argument("--steps", type=int, default=steps)
    p.add_argument("--eval-episodes", type=int, default=eval_episodes)
    p.add_argument("--seed", type=int, default=1000, help="training seed and first evaluation seed")
    p.add_argument("--work", type=Path, default=Path("outputs") / name)
    p.add_argument("--out", type=Path, default=Path("results") / name)
