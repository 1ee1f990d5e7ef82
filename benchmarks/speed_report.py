"""Inference latency, training throughput, peak memory and checkpoint size of CasIL, its baselines and LeRobot's
ACT and Diffusion Policy, measured side by side on the same machine, data and observations.

    .venv/bin/python benchmarks/speed_report.py                       # all methods x both observation settings
    .venv/bin/python benchmarks/speed_report.py --methods casil act_closed_loop --settings kitchen_state
    .venv/bin/python benchmarks/speed_report.py --methods casil bc hbc --latency-steps 0 --before dd6abce
    .venv/bin/python benchmarks/speed_report.py --methods casil --settings kitchen_state --batch-sizes 32 128

Observation settings: `kitchen_state` (state-only `casil_kitchen`: observation.state + environment_state) and
`fetch_images` (`casil_fetch` with one 96x96 camera plus the state). Each gets a 20-demo dataset made by the
collection code (seed 0) under `--work`, reused on later runs.

Each (method, setting) cell runs in its own Python process, so its peak memory (ru_maxrss) is its own:
1. build the policy from its `configs/policy/<config>.json` the way lerobot-train builds it, with the
   dataset's statistics and LeRobot's pre/post-processors;
2. training throughput: `--train-steps` optimizer steps at the config's batch size (32) through LeRobot's
   dataset with the policy's delta timestamps (`num_workers=0`, as the benchmark uses), after 3 warm-up steps;
   data time (loading + preprocessing, and the in-memory history gather of `history_from_memory`), forward,
   backward and optimizer time (gradient clipping + step, as lerobot-train does) are timed separately, and the
   floating-point operations of one forward + backward are counted (FlopCounterMode) to give the update's
   GFLOP/s beside the machine's own float32 matmul and convolution rates (measured first, best of 5);
   `<method>_disk_history` is the same policy with LeRobot loading the history windows
   (`history_from_memory=false`); `<method>_compiled` / `_eager` force `compile_image_encoders` on / off (each
   cell gets a fresh TorchInductor cache, so a compiled cell's first step is a first compilation);
   `--batch-sizes` repeats every cell at other batch sizes; `--before GIT_REF` measures every cell a second time,
   right after, with the package as it was at that commit (`git archive`, first on PYTHONPATH);
3. `select_action` latency at batch 1 (skipped with `--latency-steps 0`), as in a control loop: the dataset's own episodes replayed in order
   (the same observations for every method; `reset()` at every episode start; from the start again if the
   dataset is shorter), `--latency-steps` steps after
   a 20-step warm-up, timing `select_action` alone (`policy_ms`) and the whole pre-process + select_action +
   post-process (`pipeline_ms`). "Decision steps" are the steps where the policy did more than its per-step
   work: CasIL's cognition-generator calls (skill starts), a chunked policy's chunk recomputation;
4. checkpoint size: `save_pretrained` folder (model.safetensors + config).

The policies are trained for only `--train-steps`, so their actions are meaningless; CasIL's skills still
switch (its generator runs at most once per skill of the prior, K per episode), which is what the latency of
the generator steps needs. Methods: casil, bc, hbc (this package's configs), act (LeRobot's default config:
chunk 100, runs 100 steps open-loop), act_closed_loop (same, `n_action_steps=1`: a fresh chunk every step),
act_cpu (the benchmark's CPU-sized ACT), diffusion (LeRobot's default: horizon 64, 32 action steps, 100
denoising steps; its cell is capped at 128 replayed steps and 5 training steps, see STEP_CAPS). ACT and
Diffusion use `pretrained_backbone_weights=null` (no download here).

Writes `<out>/speed.json` and `<out>/speed.md`. Thread count: `--threads` (default 2, this machine's cores).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
METHODS = {
    # name: (label, config file under configs/policy, policy overrides)
    "casil": ("CasIL", "casil", {}),
    "bc": ("BC", "bc", {}),
    "hbc": ("H-BC", "hbc", {}),
    "act": ("ACT (defaults, chunk 100 open-loop)", "act_default", {}),
    "act_closed_loop": ("ACT (defaults, n_action_steps=1)", "act_default", {"n_action_steps": 1}),
    "act_cpu": ("ACT (CPU-sized, chunk 20)", "act", {}),
    "diffusion": ("Diffusion Policy (defaults)", "diffusion_default", {}),
    # The same policies with LeRobot loading each sample's history window itself (delta_timestamps), as
    # before history_from_memory: the "before" rows of the data-path comparison.
    "casil_disk_history": ("CasIL, windows loaded by LeRobot", "casil", {"history_from_memory": False}),
    "bc_disk_history": ("BC, windows loaded by LeRobot", "bc", {"history_from_memory": False}),
    "hbc_disk_history": ("H-BC, windows loaded by LeRobot", "hbc", {"history_from_memory": False}),
    # The camera backbones for training through torch.compile (compile_image_encoders, which the configs turn on)
    # or eager, whatever the config says.
    "casil_compiled": ("CasIL, compiled image encoder", "casil", {"compile_image_encoders": True}),
    "bc_compiled": ("BC, compiled image encoder", "bc", {"compile_image_encoders": True}),
    "hbc_compiled": ("H-BC, compiled image encoder", "hbc", {"compile_image_encoders": True}),
    "casil_eager": ("CasIL, eager image encoder", "casil", {"compile_image_encoders": False}),
    "bc_eager": ("BC, eager image encoder", "bc", {"compile_image_encoders": False}),
    "hbc_eager": ("H-BC, eager image encoder", "hbc", {"compile_image_encoders": False}),
}
# Diffusion Policy's defaults take ~35 s per chunk (100 denoising steps of a 250 M-parameter U-Net) and ~12 s
# per training step at batch 32 on 2 CPU cores, so its cell is capped: 4 chunk recomputations, 5 timed steps.
STEP_CAPS = {"diffusion": {"latency_steps": 128, "train_steps": 5}}
WARMUP_STEPS = 20
DEFAULT_METHODS = ["casil", "bc", "hbc", "act", "act_closed_loop", "diffusion"]
SETTINGS = {
    # name: (env, images, control budget in ms per step: the env's control period)
    "kitchen_state": ("kitchen", False, 80.0),
    "fetch_images": ("fetch", True, 40.0),
}


def log(msg: str) -> None:
    print(f"[speed_report] {time.strftime('%H:%M:%S')} {msg}", flush=True)


def dataset(setting: str, work: Path, demos: int) -> Path:
    from lerobot_casil.bench.collect import collect

    env, images, _ = SETTINGS[setting]
    root = work / "data" / f"{setting}_{demos}"
    if not (root / "meta" / "info.json").exists():
        log(f"collecting {demos} {env} demos (images={images}) into {root}")
        collect(env, demos, root, f"local/speed_{setting}", seed=0, images=images, progress=False)
    return root


def load_policy_config(method: str):
    """The policy config of `configs/policy/<name>.json` plus the method's overrides (as lerobot-train reads it)."""
    from lerobot.configs import PreTrainedConfig

    _, name, overrides = METHODS[method]
    fields = json.loads((REPO / "configs" / "policy" / f"{name}.json").read_text())
    policy_fields = dict(fields["policy"])
    kind = policy_fields.pop("type")
    return PreTrainedConfig.get_choice_class(kind)(**{**policy_fields, **overrides}), int(fields["batch_size"])


def percentiles(ms: list[float]) -> dict:
    a = np.asarray(ms)
    if a.size == 0:
        return {}
    return {"p50": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "mean": float(a.mean()), "n": int(a.size)}


def is_decision_step(policy) -> bool:
    """Will this select_action call do more than the per-step work (skill start, chunk recomputation)?"""
    if hasattr(policy, "_state") and policy.name == "casil":
        return policy._state is None or bool(policy._state.need_new.any())
    queue = getattr(policy, "_action_queue", None)
    if queue is not None:
        return len(queue) == 0
    queues = getattr(policy, "_queues", None)
    if isinstance(queues, dict) and "action" in queues:
        return len(queues["action"]) == 0
    return False


def measure_cell(method: str, root: Path, args) -> dict:
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    import lerobot_casil  # noqa: F401  (registers the policy types)
    from lerobot_casil.policies.common.history import with_history

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    cfg, batch_size = load_policy_config(method)
    batch_size = args.batch_size or batch_size
    meta = LeRobotDatasetMetadata("local/speed", root=root)
    policy = make_policy(cfg, ds_meta=meta)
    pre, post = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    n_params = sum(p.numel() for p in policy.parameters())

    # --- training throughput
    train_set = LeRobotDataset("local/speed", root=root, delta_timestamps=resolve_delta_timestamps(cfg, meta))
    loader = torch.utils.data.DataLoader(train_set, batch_size=batch_size, shuffle=True, num_workers=0,
                                         drop_last=True)
    preset = cfg.get_optimizer_preset()
    optimizer = preset.build(policy.get_optim_params())
    policy.train()
    data_s, forward_s, backward_s, optimizer_s = [], [], [], []
    it = iter(loader)
    for step in range(3 + args.train_steps):
        t0 = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        batch = pre(batch)
        if getattr(cfg, "history_from_memory", False):  # the window gather is data time too
            batch = with_history(policy._frames, batch)
        t1 = time.perf_counter()
        loss, _ = policy.forward(batch)
        t2 = time.perf_counter()
        loss.backward()
        t3 = time.perf_counter()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), preset.grad_clip_norm)  # as lerobot-train does
        optimizer.step()
        optimizer.zero_grad()
        t4 = time.perf_counter()
        if step == 0:
            first_step_s = t4 - t0  # includes torch.compile's compilation when the config asks for it
        if step >= 3:
            data_s.append(t1 - t0)
            forward_s.append(t2 - t1)
            backward_s.append(t3 - t2)
            optimizer_s.append(t4 - t3)
    train_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    compute_s = np.add(np.add(forward_s, backward_s), optimizer_s)
    step_s = float(np.mean(data_s) + np.mean(compute_s))
    flops = update_flops(policy, batch)

    # --- checkpoint size
    with tempfile.TemporaryDirectory() as tmp:
        policy.save_pretrained(tmp)
        ckpt_mb = sum(f.stat().st_size for f in Path(tmp).iterdir()) / 2**20

    # --- select_action latency on the dataset's episodes, replayed in order
    replay = LeRobotDataset("local/speed", root=root)
    frames = []
    for i in range(min(len(replay), args.latency_steps)):
        item = replay[i]
        obs = {k: v[None] for k, v in item.items() if k.startswith("observation.")}
        frames.append((int(item["episode_index"]), obs, item["task"]))
    # A dataset with fewer frames than --latency-steps is replayed again from its first episode.
    frames = [frames[i % len(frames)] for i in range(args.latency_steps)] if frames else []
    policy.eval()
    policy_ms, pipeline_ms, decision_ms, other_ms = [], [], [], []
    with torch.inference_mode():
        for _, obs, task in frames[:WARMUP_STEPS]:  # warm-up pass, then replay from the first frame (none: skip)
            post(policy.select_action(pre({**obs, "task": [task]})))
        episode = None
        for ep, obs, task in frames:
            if ep != episode:
                policy.reset()
                episode = ep
            t0 = time.perf_counter()
            batch = pre({**obs, "task": [task]})
            decision = is_decision_step(policy)
            t1 = time.perf_counter()
            action = policy.select_action(batch)
            t2 = time.perf_counter()
            post(action)
            t3 = time.perf_counter()
            ms = (t2 - t1) * 1e3
            policy_ms.append(ms)
            pipeline_ms.append((t3 - t0) * 1e3)
            (decision_ms if decision else other_ms).append(ms)
    return {
        "method": method,
        "label": METHODS[method][0],
        "parameters": n_params,
        "batch_size": batch_size,
        "train_data_s_per_step": float(np.mean(data_s)),
        "train_compute_s_per_step": float(np.mean(compute_s)),
        "train_forward_s_per_step": float(np.mean(forward_s)),
        "train_backward_s_per_step": float(np.mean(backward_s)),
        "train_optimizer_s_per_step": float(np.mean(optimizer_s)),
        "train_first_step_s": first_step_s,
        "train_gflop_per_step": flops / 1e9,
        "train_gflop_per_s": flops / 1e9 / float(np.mean(np.add(forward_s, backward_s))),
        "optimizer": preset.type,
        "train_samples_per_s": batch_size / step_s,
        "train_compute_samples_per_s": batch_size / float(np.mean(compute_s)),
        "peak_rss_mb": train_rss,
        "baseline_rss_mb": base_rss,
        "checkpoint_mb": ckpt_mb,
        "policy_ms": percentiles(policy_ms),
        "pipeline_ms": percentiles(pipeline_ms),
        "decision_step_ms": percentiles(decision_ms),
        "other_step_ms": percentiles(other_ms),
        "episodes_replayed": sum(1 for i, f in enumerate(frames) if i == 0 or f[0] != frames[i - 1][0]),
        "threads": args.threads,
    }


def update_flops(policy, batch) -> float:
    """Floating-point operations of one forward + backward pass on `batch` (PyTorch's FlopCounterMode: matmuls
    and convolutions, the ops that carry almost all of them), counted eagerly (compiled modules too)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    with torch._dynamo.config.patch(disable=True), FlopCounterMode(display=False) as counter:
        loss, _ = policy.forward(batch)
        loss.backward()
    policy.zero_grad()
    return float(counter.get_total_flops())


def machine_peaks(threads: int) -> dict:
    """The machine's float32 rates that bound a training step: a large square matmul (the BLAS peak, what the
    transformers' linear layers can reach at best) and one mid-sized 3x3 convolution like the CNN's second
    layer (oneDNN's convolution rate)."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    x, conv = torch.randn(256, 32, 48, 48).contiguous(memory_format=torch.channels_last), torch.nn.Conv2d(32, 64, 3, 2, 1)

    def rate(fn, flop: float, reps: int = 5, rounds: int = 5) -> float:
        """The best of `rounds`: this shared VM's rate drops for seconds at a time."""
        fn()
        best = 0.0
        for _ in range(rounds):
            t0 = time.perf_counter()
            for _ in range(reps):
                fn()
            best = max(best, flop * reps / (time.perf_counter() - t0) / 1e9)
        return best

    with torch.no_grad():
        return {"matmul_gflop_per_s": rate(lambda: a @ b, 2 * 2048**3),
                "conv_gflop_per_s": rate(lambda: conv(x), 2 * 256 * 24 * 24 * 64 * 32 * 9)}


def run_cell_subprocess(method: str, setting: str, root: Path, args, batch_size: int = 0,
                        code: tuple[str, Path] | None = None) -> dict:
    """One cell in a fresh interpreter (own peak memory, no warm caches from other methods). `code`: (git ref,
    folder) of an exported earlier version of the package to measure instead of the working tree's."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "cell.json"
        caps = STEP_CAPS.get(method, {})
        train_steps = min(args.train_steps, caps.get("train_steps", args.train_steps))
        latency_steps = min(args.latency_steps, caps.get("latency_steps", args.latency_steps))
        cmd = [sys.executable, __file__, "--_cell", method, str(root), str(out), "--threads", str(args.threads),
               "--train-steps", str(train_steps), "--latency-steps", str(latency_steps), "--batch-size", str(batch_size)]
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        # A fresh TorchInductor cache per cell: a compiled cell's first step is a first compilation, as on a new
        # machine, not a cache hit from an earlier run.
        env["TORCHINDUCTOR_CACHE_DIR"] = str(Path(tmp) / "inductor")
        if code is not None:  # the exported package comes first on the path, before the installed working tree
            env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(code[1]), env.get("PYTHONPATH")]))
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"[speed_report] {method} on {setting} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}")
        cell = json.loads(out.read_text())
    cell["setting"] = setting
    cell["code"] = code[0] if code else "working tree"
    if code:
        cell["label"] = f"{cell['label']} @ {code[0]}"
    return cell


def export_code(ref: str, work: Path) -> Path:
    """The package as it was at git `ref`, exported (git archive) into a folder under `work`."""
    dest = work / "code" / ref
    if not (dest / "lerobot_casil").is_dir():
        dest.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "archive", ref, "lerobot_casil"], cwd=REPO, capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    return dest


def fmt(stats: dict, key: str) -> str:
    return f"{stats[key]:.2f}" if stats else "-"


def write_outputs(cells: list[dict], args, machine: str, costs: list[dict] | None = None,
                  peaks: dict | None = None) -> None:
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": machine, "threads": args.threads, "train_steps": args.train_steps,
            "latency_steps": args.latency_steps, "step_caps": STEP_CAPS, "command": " ".join(sys.argv),
            "machine_peaks": peaks or {}, "alignment_cost": costs or []}
    (args.out / "speed.json").write_text(json.dumps({**meta, "cells": cells}, indent=2))
    lines = [
        "# Speed: select_action latency, training throughput, memory, checkpoint size",
        "",
        f"Made by `.venv/bin/python benchmarks/speed_report.py` ({machine}, {args.threads} torch threads; "
        f"{args.latency_steps} replayed steps at batch 1 after a 20-step warm-up; {args.train_steps} timed "
        "training steps at the config's batch size after 3 warm-up steps). `policy` = select_action alone, "
        "`pipeline` = pre-process + select_action + post-process. Diffusion Policy's cell is capped at "
        f"{STEP_CAPS['diffusion']['latency_steps']} steps and {STEP_CAPS['diffusion']['train_steps']} training "
        "steps (it is that slow here). Decision steps: CasIL's cognition-generator "
        "calls, a chunked policy's chunk recomputation. Ratios: ACT closed-loop p50 / this p50, and this p50 / "
        "the env's control period.",
    ]
    for setting in dict.fromkeys(c["setting"] for c in cells):
        rows = [c for c in cells if c["setting"] == setting]
        budget = SETTINGS[setting][2]
        act_cl = next((c for c in rows if c["method"] == "act_closed_loop" and c["policy_ms"]), None)
        lines += ["", f"## {setting} (control period {budget:.0f} ms)"]
        latency_rows = [c for c in rows if c["policy_ms"]]
        if latency_rows:
            lines += [
            "",
            "| method | params | policy p50 ms | p99 | max | mean | pipeline p50 | decision steps (n, p50, max) "
            "| ACT closed-loop p50 / p50 | p50 / control period | train samples/s (data+compute) "
            "| compute-only samples/s | peak RSS MB | checkpoint MB |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
            ]
        for c in latency_rows:
            p, d = c["policy_ms"], c["decision_step_ms"]
            speedup = f"{act_cl['policy_ms']['p50'] / p['p50']:.1f}x" if act_cl else "-"
            dec = f"{d['n']}, {d['p50']:.2f}, {d['max']:.2f}" if d else "0"
            lines.append(
                f"| {c['label']}{' (reused)' if c.get('reused') else ''} | {c['parameters'] / 1e6:.2f} M | {p['p50']:.2f} | {p['p99']:.2f} | {p['max']:.2f} "
                f"| {p['mean']:.2f} | {fmt(c['pipeline_ms'], 'p50')} | {dec} | {speedup} "
                f"| {p['p50'] / budget * 100:.2f} % | {c['train_samples_per_s']:.1f} "
                f"| {c['train_compute_samples_per_s']:.1f} | {c['peak_rss_mb']:.0f} | {c['checkpoint_mb']:.1f} |"
            )
        lines += [
            "",
            f"Training steps, {setting}: where a step's time goes (data = LeRobot's loading + preprocessing + the "
            "in-memory history gather; compute = forward, backward, Adam)",
            "",
            "| method | batch | train samples/s | data ms/step | compute ms/step | data share | compute share "
            "| peak RSS MB |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for c in rows:
            data, compute = 1e3 * c["train_data_s_per_step"], 1e3 * c["train_compute_s_per_step"]
            lines.append(f"| {c['label']} | {c['batch_size']} | {c['train_samples_per_s']:.1f} | {data:.1f} "
                         f"| {compute:.1f} | {100 * data / (data + compute):.0f} % "
                         f"| {100 * compute / (data + compute):.0f} % | {c['peak_rss_mb']:.0f} |")
        update_rows = [c for c in rows if "train_gflop_per_step" in c]
        if update_rows:
            matmul = (peaks or {}).get("matmul_gflop_per_s")
            lines += [
                "",
                f"The update, {setting}: forward, backward and optimizer (gradient clipping + step) per step; GFLOP "
                "counted by PyTorch's FlopCounterMode (matmuls and convolutions); the rate is GFLOP over forward + "
                "backward time"
                + (f"; the machine's float32 matmul rate is {matmul:.0f} GFLOP/s, its 3x3-convolution rate "
                   f"{peaks['conv_gflop_per_s']:.0f} GFLOP/s" if matmul else ""),
                "",
                "| method | batch | optimizer | forward ms | backward ms | optimizer ms | GFLOP/step | GFLOP/s "
                "| of matmul peak | first step s |",
                "|---|---|---|---|---|---|---|---|---|---|",
            ]
            for c in update_rows:
                share = f"{100 * c['train_gflop_per_s'] / matmul:.0f} %" if matmul else "-"
                lines.append(
                    f"| {c['label']} | {c['batch_size']} | {c['optimizer']} | {1e3 * c['train_forward_s_per_step']:.1f} "
                    f"| {1e3 * c['train_backward_s_per_step']:.1f} | {1e3 * c['train_optimizer_s_per_step']:.1f} "
                    f"| {c['train_gflop_per_step']:.2f} | {c['train_gflop_per_s']:.1f} | {share} "
                    f"| {c['train_first_step_s']:.1f} |")
    if costs:
        lines += ["", "## Alignment cost (controller_em, 4 skills, 10 synthetic episodes per length)", "",
                  "| T | seconds per episode | us per frame x skill |", "|---|---|---|"]
        lines += [f"| {c['T']} | {c['seconds_per_episode']:.3f} | {c['us_per_frame_skill']:.2f} |" for c in costs]
    (args.out / "speed.md").write_text("\n".join(lines) + "\n")
    log(f"wrote {args.out / 'speed.md'} and speed.json")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--methods", nargs="+", default=DEFAULT_METHODS, choices=list(METHODS))
    p.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    p.add_argument("--demos", type=int, default=20, help="demos per dataset")
    p.add_argument("--train-steps", type=int, default=20, help="timed training steps (after 3 warm-up steps)")
    p.add_argument("--latency-steps", type=int, default=1000,
                   help="timed select_action steps (after a 20-step warm-up; 0: training only)")
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[0],
                   help="training batch sizes, one cell each (0: the config's, 32)")
    p.add_argument("--before", metavar="GIT_REF",
                   help="also measure every cell with the package as it was at this commit, side by side")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--cost-lengths", nargs="*", type=int, default=[250, 500, 1000, 2000, 5000],
                   help="episode lengths of the alignment-cost table (none: skip it)")
    p.add_argument("--work", type=Path, default=REPO / "outputs" / "speed")
    p.add_argument("--out", type=Path, default=REPO / "results" / "speed")
    p.add_argument("--reuse", nargs="*", default=[], choices=list(METHODS),
                   help="methods whose cells are taken from the existing <out>/speed.json instead of measured again "
                        "(e.g. diffusion, ~10 minutes here); they are marked 'reused' in the JSON")
    p.add_argument("--batch-size", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--_cell", nargs=3, help=argparse.SUPPRESS)
    p.add_argument("--_peaks", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args._cell:
        method, root, out = args._cell
        cell = measure_cell(method, Path(root), args)
        Path(out).write_text(json.dumps(cell))
        return
    if args._peaks:
        Path(args._peaks).write_text(json.dumps(machine_peaks(args.threads)))
        return
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}"
    old_cells = {}
    if args.reuse:
        old = json.loads((args.out / "speed.json").read_text()) if (args.out / "speed.json").is_file() else {}
        old_cells = {(c["method"], c["setting"]): {**c, "reused": True} for c in old.get("cells", [])}
    codes = [None] + ([(args.before, export_code(args.before, args.work))] if args.before else [])
    peaks = measure_peaks(args)
    log(f"machine: matmul {peaks['matmul_gflop_per_s']:.0f} GFLOP/s, conv {peaks['conv_gflop_per_s']:.0f} GFLOP/s")
    cells = []
    for setting in args.settings:
        root = dataset(setting, args.work, args.demos)
        for method in args.methods:
            if method in args.reuse:
                if (method, setting) not in old_cells:
                    raise SystemExit(f"[speed_report] --reuse {method}: no {setting} cell in {args.out / 'speed.json'}")
                cells.append(old_cells[(method, setting)])
                log(f"{setting} {method}: reused from {args.out / 'speed.json'}")
                continue
            for batch_size in args.batch_sizes:
                for code in codes:  # before and after one right after the other, so the VM's drift hits both
                    t0 = time.time()
                    cell = run_cell_subprocess(method, setting, root, args, batch_size, code)
                    cells.append(cell)
                    pm = cell["policy_ms"]
                    latency = (f"select_action p50 {pm['p50']:.2f} ms p99 {pm['p99']:.2f} max {pm['max']:.2f}; "
                               if pm else "")
                    log(f"{setting} {cell['label']} batch {cell['batch_size']}: {latency}"
                        f"train {cell['train_samples_per_s']:.1f} samples/s; peak {cell['peak_rss_mb']:.0f} MB "
                        f"({time.time() - t0:.0f} s)")
                    write_outputs(cells, args, machine, peaks=peaks)  # partial results survive an interrupted run
    costs = []
    if args.cost_lengths:
        from lerobot_casil.bench.alignment_cost import cost

        costs = cost(args.cost_lengths)
    write_outputs(cells, args, machine, costs, peaks)


def measure_peaks(args) -> dict:
    """machine_peaks in a fresh interpreter, like the cells."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "peaks.json"
        subprocess.run([sys.executable, __file__, "--_peaks", str(out), "--threads", str(args.threads)], cwd=REPO,
                       check=True, capture_output=True)
        return json.loads(out.read_text())


if __name__ == "__main__":
    main()
