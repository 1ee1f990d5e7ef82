"""Resume vs an uninterrupted run: does `lerobot-train --resume=true` after a stop end where the whole run does?

    .venv/bin/python benchmarks/resume_report.py                  # fetch, 50 demos, 1500 steps, stop at 750
    .venv/bin/python benchmarks/resume_report.py --steps 600 --eval-episodes 20

1. The whole run: `lerobot-train` of `configs/policy/casil.json` for `--steps` steps, saving a checkpoint half-way.
2. The interrupted run: a copy of that run folder as it was at the half-way checkpoint (the later checkpoint
   removed, `last` pointing at the half-way one, `output_dir` in its train_config.json pointing at the copy),
   resumed with `lerobot-train --config_path=<its train_config.json> --resume=true` to the end.
3. Both final checkpoints are evaluated with `lerobot-eval` on the same episodes.

Reported: the largest weight difference, the training loss logged at the end, and the success rate. The two runs
are not bit-identical past the first epoch in LeRobot 0.6.1 (see the README: the RNG is restored before the
DataLoader draws its base seed, and accelerate resets the sampler's epoch), so the question is whether the
*metrics* agree. Writes `<out>/resume.json` and `<out>/resume.md`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import time

from lerobot_casil.bench.runs import BIN, LOCAL_TRAIN_ARGS, add_run_arguments, collected_dataset, evaluate, logger, run_cli

TAG = "resume"
log = logger(TAG)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_run_arguments(p, "resume", steps=1500, eval_episodes=50)
    args = p.parse_args(argv)
    if args.steps < 2 or args.steps % 2:
        p.error("--steps must be an even number >= 2 (the stop is at half of it)")
    from safetensors.torch import load_file

    args.work.mkdir(parents=True, exist_ok=True)
    data = collected_dataset(args.env, args.demos, args.work, log)
    half, end = f"{args.steps // 2:06d}", f"{args.steps:06d}"
    whole, resumed = args.work / "whole", args.work / "resumed"
    shutil.rmtree(whole, ignore_errors=True)
    shutil.rmtree(resumed, ignore_errors=True)
    log(f"whole run: {args.steps} steps, checkpoint at {args.steps // 2}")
    t0 = time.perf_counter()
    whole_log = run_cli([
        str(BIN / "lerobot-train"), "--config_path=configs/policy/casil.json", f"--dataset.root={data}",
        f"--dataset.repo_id=local/casil_{args.env}_{args.demos}", f"--output_dir={whole}", f"--steps={args.steps}",
        f"--save_freq={args.steps // 2}", f"--seed={args.seed}", f"--log_freq={args.steps // 10}", *LOCAL_TRAIN_ARGS,
    ], args.work / "whole.log", TAG)  # fmt: skip
    whole_s = time.perf_counter() - t0

    # The interrupted run: the folder as it was when the half-way checkpoint had just been written.
    shutil.copytree(whole, resumed, symlinks=True)
    shutil.rmtree(resumed / "checkpoints" / end)
    (resumed / "checkpoints" / "last").unlink()
    (resumed / "checkpoints" / "last").symlink_to(half)
    cfg = resumed / "checkpoints" / half / "pretrained_model" / "train_config.json"
    cfg.write_text(json.dumps({**json.loads(cfg.read_text()), "output_dir": str(resumed)}, indent=4))
    log(f"interrupted run: resuming from step {args.steps // 2}")
    t0 = time.perf_counter()
    resumed_log = run_cli(
        [str(BIN / "lerobot-train"), f"--config_path={cfg}", "--resume=true"], args.work / "resumed.log", TAG
    )
    resumed_s = time.perf_counter() - t0

    rows = {}
    for name, folder, text, seconds in (("uninterrupted", whole, whole_log, whole_s),
                                        ("stopped and resumed", resumed, resumed_log, resumed_s)):  # fmt: skip
        ckpt = folder / "checkpoints" / end / "pretrained_model"
        log(f"{name}: evaluating {args.eval_episodes} episodes")
        overall = evaluate(ckpt, args.env, args.eval_episodes, args.seed, args.work / f"eval_{folder.name}", TAG)
        losses = [float(v) for v in re.findall(r"step:\S+ .*? loss:([0-9.]+)", text)]
        rows[name] = {"final_loss": losses[-1], "success": overall["pc_success"] / 100.0, "train_s": seconds}
    a = load_file(whole / "checkpoints" / end / "pretrained_model" / "model.safetensors")
    b = load_file(resumed / "checkpoints" / end / "pretrained_model" / "model.safetensors")
    max_diff = max(float((a[k] - b[k]).abs().max()) for k in a)
    scale = max(float(a[k].abs().max()) for k in a)
    data_order = re.search(r"Resuming data order at epoch (\d+), sample (\d+)", resumed_log)

    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}"
    result = {"env": args.env, "demos": args.demos, "steps": args.steps, "stop_at": args.steps // 2,
              "eval_episodes": args.eval_episodes, "seed": args.seed, "machine": machine,
              "resumed_data_order": data_order.group(0) if data_order else None,
              "max_weight_diff": max_diff, "max_abs_weight": scale, "rows": rows}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "resume.json").write_text(json.dumps(result, indent=1))
    lines = [
        f"CasIL on {args.env} ({args.demos} demos), {args.steps} steps at batch 32 through `lerobot-train`: one run "
        f"uninterrupted, one stopped at step {args.steps // 2} and resumed with `--resume=true` "
        f"({result['resumed_data_order'] or 'data order not reported'}); both scored by `lerobot-eval` on "
        f"{args.eval_episodes} episodes (seeds from {args.seed}). {machine}. Made by "
        f"`.venv/bin/python benchmarks/resume_report.py --env {args.env} --demos {args.demos} --steps {args.steps} "
        f"--eval-episodes {args.eval_episodes}`.",
        "",
        "| run | training loss at the last step | success |",
        "|---|---|---|",
        *[f"| {n} | {r['final_loss']:.3f} | {100 * r['success']:.1f} % |" for n, r in rows.items()],
        "",
        f"Largest weight difference between the two final checkpoints: {max_diff:.2e} (largest weight {scale:.2f}).",
    ]
    (args.out / "resume.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
