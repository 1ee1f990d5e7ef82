"""The paper's comparison as one command: methods x envs x demo counts x seeds, through LeRobot's own CLIs.

    .venv/bin/python benchmarks/benchmark.py --preset quick          # well under an hour on a 2-core CPU
    .venv/bin/python benchmarks/benchmark.py --preset full           # the whole grid (see the README for its time)
    .venv/bin/python benchmarks/benchmark.py --methods casil bc --envs kitchen --demos 20 100 --seeds 3 --steps 3000

Every cell (method, env, demos, seed) is: a state-only dataset of the first N expert demos (`casil-collect`
code, collection seed 0, so the 20-demo set is the first 20 of the 100-demo set), `lerobot-train` with the
method's config under `configs/policy/` for the same number of steps and batch size as every other method
(`--steps`, and the batch size each config sets: 32 for all), and `lerobot-eval` on the same evaluation
episodes (seeds 1000, 1001, ... of `lerobot-eval`, disjoint from the demo seeds). Kitchen and maze also report
the mean number of subtasks completed (their reward is 1 per newly completed subtask, so `lerobot-eval`'s
`avg_sum_reward` is that count).

Observations (`--observations`): `state` (robot state + the objects' state, the default) or `camera`: what
`lerobot-record` writes, one camera stored as an MP4 video feature (`--image-size` pixels square) and only the
robot's own state, evaluated with `--env.obs_type=pixels_robot_state`. `--perturb` evaluates under action noise
and random pushes (`EVAL_PERTURBATION`); fetch needs it to tell methods apart. Each cell also records the
training samples/s and data share (from lerobot-train's log), wall times and the training run's peak RSS.

Learning curves (`--curve-every N`): training saves a checkpoint every N steps and each one is scored by
`lerobot-eval` on the same episodes; the cell keeps the curve and its plateau step (the first checkpoint within
`PLATEAU_*_TOLERANCE` of the curve's best), and the outputs add a curve table and `learning_curves.png`.
Training budgets (`--steps 1500 3000 6000 12000`): one separate run per budget, smallest first, each with
LeRobot's learning-rate schedule fitted to its own length, so every point is what a user training that long
gets (a `--curve-every` checkpoint has not had its learning rate decayed yet); the main table is the largest
budget's, and the outputs add a success-by-budget table with each row's plateau budget and `budget_curves.png`.

Resumable: a finished cell's result is `<work>/cells/<cell>.json` (the name holds the method, env, demos,
seed, steps and evaluation episodes) and is skipped on the next run (delete it to redo the cell). A cell whose
training was interrupted after a checkpoint continues it (`lerobot-train --resume=true` from the run's last
checkpoint), and checkpoints already scored are not scored again. The training run lives in
`<work>/runs/<run>`, the cell's name less its evaluation episodes: with `--keep-checkpoints`, a later grid that
differs only in `--eval-episodes` (100 episodes for the final table, say) scores the kept checkpoints on the new
episodes and trains nothing. Writes `<out>/results.json` (the rows and
every cell of the grid by name), `<out>/results.md` (methods as rows, as in the paper's Tables 2 and 3: mean +-
std over seeds) and `<out>/success_vs_demos.png`. `--import-cells` takes the cells of earlier runs'
results.json files (another machine's, or a work folder that is gone): a grid split over machines or sessions
continues from them and trains only what none of them holds.

Learning rates (`--lr 2.5e-4 5e-4 1e-3`): each value is a separate cell per method (`--policy.optimizer_lr`,
the peak of the method's own schedule; the rest of the schedule is the config's), a row of its own in the
tables, for the per-method sweep of a tuning env. Without `--lr` every method trains at its config's rate.

Methods: casil, casil_wo_cognition (the paper's "CasIL w/o Cognition"), casil_oracle (CasIL on the expert's true
phases: an upper bound that shows what alignment costs), the ablations casil_state_end, casil_window_pos,
casil_window_clock, casil_skill_pos, casil_across_skills, casil_no_history, casil_state_actions, casil_state_noise,
casil_l1, casil_gmm and casil_ema (one CasIL setting each, see METHODS), the sizes casil_bc_size and
casil_low_level_bc_size, bc, bc_small, bc_large, bc_no_history, bc_state_noise, bc_l1, bc_gmm, bc_ema, hbc,
hbc_ema, act and diffusion (LeRobot's, with the CPU-sized configs `configs/policy/act.json` / `diffusion.json`;
`act_default` / `diffusion_default` use LeRobot's defaults), option_gail (Option-GAIL: the hbc cell's training,
then `casil-option-gail` online from that checkpoint for `--option-gail-env-steps` env steps in the evaluation
env, every checkpoint scored by lerobot-eval: its cell keeps the success-vs-env-steps curve; an interrupted
option_gail cell keeps its H-BC start and the scores of its checkpoints, and resumes the online run). The Humanoid
tasks are not run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from lerobot_casil.bench.runs import (BIN, EVAL_PERTURBATION, LOCAL_TRAIN_ARGS, collected_dataset, eval_env_args, evaluate,
                                      logger, quiet_library_output, run_cli, training_rates)

METHODS = {
    # name: (label, lerobot-train arguments)
    "casil": ("CasIL", ["--config_path=configs/policy/casil.json"]),
    # Upper bound, not a method a user can run on real demos: CasIL trained on the scripted expert's true phases
    # (written into a copy of the dataset by `casil-annotate --from-expert-phases`) instead of the offline
    # aligner's. It separates what the alignment costs from what the rest of CasIL does.
    "casil_oracle": ("CasIL, oracle skill labels (upper bound)",
                     ["--config_path=configs/policy/casil.json", "--policy.aligner=annotations"]),
    # CasIL trained on the labels of the `controller_em` aligner instead of the default one (a user's
    # `--policy.aligner=controller_em`): what the choice of aligner costs or gains in success.
    "casil_controller_em": ("CasIL, controller_em labels",
                            ["--config_path=configs/policy/casil.json", "--policy.aligner=controller_em"]),
    # CasIL whose steps-left head reads only the current state and skill, not the skill's steps so far
    # (`termination_input="state"`): the ablation of what the skill ending reads.
    "casil_state_end": ("CasIL, skill end read from the state",
                        ["--config_path=configs/policy/casil.json", "--policy.termination_input=state"]),
    # The low level's step positions: window slots (`step_positions="window"`, the default since it was
    # measured; named so that cells made before that stay apart) or in-skill step indices (the earlier default).
    "casil_window_pos": ("CasIL, window positions in the low level",
                         ["--config_path=configs/policy/casil.json", "--policy.step_positions=window",
                          "--policy.termination_clock=false"]),
    # ... and the skill's clock given to the steps-left head alone (`termination_clock`).
    "casil_window_clock": ("CasIL, window positions, clock in the steps-left head",
                           ["--config_path=configs/policy/casil.json", "--policy.step_positions=window",
                            "--policy.termination_clock=true"]),
    "casil_skill_pos": ("CasIL, in-skill positions in the low level",
                        ["--config_path=configs/policy/casil.json", "--policy.step_positions=skill"]),
    # The low level's window (`skill_local_history`, `mark_earlier_skills`). The default (method `casil`, since
    # session 39): the window runs across skill switches and marks the earlier skills' steps; `casil` cells made
    # before that are the paper's skill-local reset, `casil_skill_local`.
    "casil_skill_local": ("CasIL, skill-local low-level window (reset at each switch)",
                          ["--config_path=configs/policy/casil.json", "--policy.skill_local_history=true"]),
    "casil_across_skills": ("CasIL, low-level window across skill switches",
                            ["--config_path=configs/policy/casil.json", "--policy.skill_local_history=false",
                             "--policy.mark_earlier_skills=false"]),
    "casil_marked_skills": ("CasIL, window across switches, earlier skills marked",
                            ["--config_path=configs/policy/casil.json", "--policy.skill_local_history=false",
                             "--policy.mark_earlier_skills=true"]),
    "casil_wo_cognition": ("CasIL w/o Cognition", ["--config_path=configs/policy/casil_wo_cognition.json"]),
    # Equal footing the third way: CasIL's transformers (generator and low level) at BC's size (4 layers, FF
    # 1536) instead of the paper's 2 layers / FF 512, so its action network is as large as BC's whole model.
    "casil_bc_size": ("CasIL, transformers at BC's size", ["--config_path=configs/policy/casil.json",
                                                          "--policy.n_layers=4", "--policy.dim_feedforward=1536"]),
    # The same with the generator at the paper's size: only the network from observations to actions grows.
    "casil_low_level_bc_size": ("CasIL, low level at BC's size", ["--config_path=configs/policy/casil.json",
                                                                  "--policy.low_level_n_layers=4",
                                                                  "--policy.low_level_dim_feedforward=1536"]),
    "bc": ("BC", ["--config_path=configs/policy/bc.json"]),
    # Equal footing the other way: BC's transformer at the size of CasIL's low level (2 layers, FF 512) instead
    # of BC's default, which matches CasIL's total parameter count.
    "bc_small": ("BC, CasIL's action-network size", ["--config_path=configs/policy/bc_small.json"]),
    # And BC grown to casil_bc_size's total (FF 4352: 4.86 M against 4.77 M), for the equal-total comparison.
    "bc_large": ("BC, casil_bc_size's total size", ["--config_path=configs/policy/bc.json",
                                                    "--policy.dim_feedforward=4352"]),
    "hbc": ("H-BC", ["--config_path=configs/policy/hbc.json"]),
    # The history ablation: each action from the current observation alone (H-BC's low level reads no history
    # either), against the default 8-step windows of BC and of CasIL's low level.
    "bc_no_history": ("BC, current observation only", ["--config_path=configs/policy/bc.json",
                                                        "--policy.history_length=1"]),
    "casil_no_history": ("CasIL, current observation only", ["--config_path=configs/policy/casil.json",
                                                             "--policy.history_length=1"]),
    # The history kept for the generator and for telling when a skill is over, the actions from the skill and the
    # current observation alone (`action_input="state"`): the history without a path from it to the actions.
    "casil_state_actions": ("CasIL, actions from the current observation", ["--config_path=configs/policy/casil.json",
                                                                           "--policy.action_input=state"]),
    # Training-time noise on the state inputs (`state_noise_std`, in normalised units), the same setting for CasIL
    # and BC: does seeing states a little off the demos' close the few-demo gap?
    "casil_state_noise": ("CasIL, state noise 0.1 in training", ["--config_path=configs/policy/casil.json",
                                                               "--policy.state_noise_std=0.1"]),
    "bc_state_noise": ("BC, state noise 0.1 in training", ["--config_path=configs/policy/bc.json",
                                                         "--policy.state_noise_std=0.1"]),
    # The action loss (`action_loss`): an L1 regression of the actions (the conditional median, as ACT trains)
    # instead of the default squared error (the conditional mean), the same setting for CasIL and BC.
    "casil_l1": ("CasIL, L1 action loss", ["--config_path=configs/policy/casil.json", "--policy.action_loss=l1"]),
    "bc_l1": ("BC, L1 action loss", ["--config_path=configs/policy/bc.json", "--policy.action_loss=l1"]),
    # ... and a mixture of 5 Gaussians trained by its likelihood, acting by its likeliest component's mean.
    "casil_gmm": ("CasIL, Gaussian-mixture action head",
                  ["--config_path=configs/policy/casil.json", "--policy.action_loss=gmm"]),
    "bc_gmm": ("BC, Gaussian-mixture action head", ["--config_path=configs/policy/bc.json", "--policy.action_loss=gmm"]),
    # Weight averaging (`ema_decay`): each method acts with the moving average of its weights over about the last
    # 1000 steps instead of its last iterate, the same setting for CasIL, BC and H-BC. It has been the policies'
    # default since session 45, so `casil`, `bc` and `hbc` cells made since then average too; the earlier ones
    # act with their trained weights (benchmarks/weight_average_report.py scores a run both ways).
    "casil_ema": ("CasIL, weight average 0.999", ["--config_path=configs/policy/casil.json", "--policy.ema_decay=0.999"]),
    "bc_ema": ("BC, weight average 0.999", ["--config_path=configs/policy/bc.json", "--policy.ema_decay=0.999"]),
    "hbc_ema": ("H-BC, weight average 0.999", ["--config_path=configs/policy/hbc.json", "--policy.ema_decay=0.999"]),
    # H-BC's cell, then `casil-option-gail` from its checkpoint for --option-gail-env-steps in the evaluation env
    "option_gail": ("Option-GAIL", ["--config_path=configs/policy/hbc.json"]),
    "act": ("ACT (CPU-sized)", ["--config_path=configs/policy/act.json"]),
    "diffusion": ("Diffusion Policy (CPU-sized)", ["--config_path=configs/policy/diffusion.json"]),
    "act_default": ("ACT (LeRobot defaults)", ["--config_path=configs/policy/act_default.json"]),
    "diffusion_default": ("Diffusion Policy (LeRobot defaults)", ["--config_path=configs/policy/diffusion_default.json"]),
}
NOT_RUN: list[str] = []
TRAINED = "trained.json"  # in a cell's run folder once its lerobot-train run has finished: time and resources
ENVS = ("kitchen", "fetch", "maze")
SUBTASK_ENVS = ("kitchen", "maze")
PRESETS = {
    # quick: the two headline methods on the env where a short CPU run already learns the task, one seed:
    # about 25 minutes on 2 cores. It checks the pipeline and shows the comparison, not the paper's result.
    "quick": dict(methods=["casil", "bc"], envs=["fetch"], demos=[20, 50], seeds=1, steps=1500, eval_episodes=50),
    # full: the grid; about 6 methods x 3 envs x 3 demo counts x 3 seeds = 162 cells of ~10-25 minutes
    # each on 2 CPU cores (roughly 40 hours), far less on a GPU machine.
    "full": dict(methods=["casil", "casil_wo_cognition", "bc", "hbc", "act", "diffusion"], envs=list(ENVS),
                 demos=[20, 50, 100], seeds=3, steps=3000, eval_episodes=50),
}


log = logger("benchmark")


def camera_size(args) -> int | None:
    return args.image_size if args.observations == "camera" else None


def dataset(env: str, demos: int, args) -> Path:
    return collected_dataset(env, demos, args.work, log, camera_size(args))


def oracle_dataset(env: str, demos: int, args) -> Path:
    """A copy of the (env, demos) dataset with the expert's true phases as subtask annotations."""
    from lerobot_casil.cli.annotate import annotate

    work = args.work
    base = dataset(env, demos, args)
    root = base.with_name(base.name + "_oracle")
    if not (root / "meta" / "info.json").is_file():
        shutil.rmtree(root, ignore_errors=True)
        tmp = root.with_name(root.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(base, tmp)
        annotate(tmp, from_expert_phases=True, report_dir=work / "reports" / root.name)
        os.replace(tmp, root)  # only a fully annotated copy gets the final name
    return root


def cell_name(method: str, env: str, demos: int, seed: int, args) -> str:
    """Everything that changes the result is in the name, so a rerun with other settings never reuses a cell
    (the defaults, state observations unperturbed, add nothing, so older cells stay valid)."""
    return _name(method, env, demos, seed, args, f"__{args.eval_episodes}eval")


def run_name(method: str, env: str, demos: int, seed: int, args) -> str:
    """The cell's training run: its name without the evaluation's episodes, so cells that differ only in how
    many episodes they score share one run (with `--keep-checkpoints`, a cell with more episodes trains nothing)."""
    return _name(method, env, demos, seed, args, "")


def run_of_cell(cell: str) -> str:
    """The run name of a cell name (`cell_name` less its evaluation's episodes)."""
    return re.sub(r"__\d+eval(?=__|$)", "", cell, count=1)


def _name(method: str, env: str, demos: int, seed: int, args, evaluation: str) -> str:
    name = f"{method}__{env}__{demos}demos__seed{seed}__{args.steps}steps{evaluation}"
    if method == "option_gail":
        name += f"__{args.option_gail_env_steps}envsteps"
    if args.curve_every:
        name += f"__curve{args.curve_every}"
    if getattr(args, "lr", None) is not None:
        name += f"__lr{args.lr:g}"
    if args.observations == "camera":
        name += f"__camera{args.image_size}"
    return name + ("__perturbed" if args.perturb else "")


def write_cell(path: Path, cell: dict) -> None:
    """Write a finished cell through a temporary file, so a half-written cell never looks finished."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(cell, indent=2))
    os.replace(tmp, path)


def run_cell(method: str, env: str, demos: int, seed: int, args) -> dict:
    name = cell_name(method, env, demos, seed, args)
    cell_path = args.work / "cells" / f"{name}.json"
    if cell_path.is_file():
        return json.loads(cell_path.read_text())
    data = oracle_dataset(env, demos, args) if method == "casil_oracle" else dataset(env, demos, args)
    run = run_name(method, env, demos, seed, args)
    run_dir = args.work / "runs" / run
    ckpt = run_dir / "checkpoints/last/pretrained_model"
    logs = args.work / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    trained = run_dir / TRAINED
    train_log_path = logs / f"{run}.train.log"
    if trained.is_file() and (ckpt / "config.json").is_file():
        # A finished training whose checkpoints were kept (an interrupted Option-GAIL cell, or a cell that
        # scores the same run on more episodes): its weights are reused, and Option-GAIL resumes its online run.
        log(f"{name}: training already finished in {run_dir}, evaluating its checkpoints")
        record = json.loads(trained.read_text())
        train_s, train_stats = record["train_s"], record["stats"]
        train_log = train_log_path.read_text() if train_log_path.is_file() else ""
    else:
        train_stats = {}
        last = run_dir / "checkpoints" / "last"
        t0 = time.perf_counter()
        if (last / "training_state").is_dir() and (last / "pretrained_model" / "train_config.json").is_file():
            # An interrupted training: lerobot-train continues from its last checkpoint (same data order,
            # optimizer and RNG state), so the scores of the checkpoints it already wrote stay valid.
            log(f"{name}: resuming the interrupted training from {last.resolve().name}")
            cmd = [str(BIN / "lerobot-train"), f"--config_path={last / 'pretrained_model' / 'train_config.json'}",
                   "--resume=true"]
        else:
            shutil.rmtree(run_dir, ignore_errors=True)
            for stale in (args.work / "evals").glob(f"{name}__*"):  # scores of an earlier run's checkpoints
                shutil.rmtree(stale, ignore_errors=True)
            run_dir.parent.mkdir(parents=True, exist_ok=True)
            log(f"{name}: training {args.steps} steps")
            cmd = [str(BIN / "lerobot-train"), *METHODS[method][1], f"--dataset.root={data}",
                   f"--dataset.repo_id=local/casil_{env}_{demos}", f"--output_dir={run_dir}", f"--steps={args.steps}",
                   f"--save_freq={args.curve_every or args.steps}", f"--seed={seed}", *LOCAL_TRAIN_ARGS,
                   *([f"--policy.optimizer_lr={lr}"] if (lr := getattr(args, "lr", None)) is not None else [])]
        train_log = run_cli(cmd, train_log_path, "benchmark", stats=train_stats)
        train_s = time.perf_counter() - t0
        trained.write_text(json.dumps({"train_s": train_s, "stats": train_stats}))
    online = option_gail(ckpt, env, name, run_dir, args) if method == "option_gail" else {}
    ckpt = Path(online.get("checkpoint", ckpt))
    log(f"{name}: evaluating {args.eval_episodes} episodes")
    t0 = time.perf_counter()
    curve = learning_curve(run_dir, env, name, args) if args.curve_every and method != "option_gail" else None
    if "overall" in online:
        overall = online.pop("overall")
    elif curve:
        overall = curve[-1].pop("overall")  # the finished run's checkpoint is the curve's last point
    else:
        overall = evaluate(ckpt, env, args.eval_episodes, args.eval_seed, args.work / "evals" / name, "benchmark",
                           eval_env_args(camera_size(args), args.perturb), videos=args.observations == "camera")
    for point in curve or []:
        point.pop("overall", None)
    result = {
        "method": method, "env": env, "demos": demos, "seed": seed, "steps": args.steps, "lr": getattr(args, "lr", None),
        "success": overall["pc_success"] / 100.0,
        # kitchen and maze: reward 1 per newly completed subtask; fetch's reward is the env's own (no subtasks)
        "subtasks": overall["avg_sum_reward"] if env in SUBTASK_ENVS else None,
        "eval_episodes": overall["n_episodes"], "train_s": train_s, "eval_s": time.perf_counter() - t0,
        "observations": args.observations, "image_size": camera_size(args), "perturbed": args.perturb,
        **({"train_peak_rss_mb": train_stats["peak_rss_mb"]} if "peak_rss_mb" in train_stats else {}),
        **training_rates(train_log),
        **{k: v for k, v in online.items() if k != "checkpoint"},
        **({"training_curve": curve, "plateau_step": plateau_step(curve, env)} if curve else {}),
    }
    if not args.keep_checkpoints:
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)  # a grid of checkpoints fills the disk
        shutil.rmtree(run_dir / "option_gail" / "checkpoints", ignore_errors=True)
    write_cell(cell_path, result)
    subtasks = "" if result["subtasks"] is None else f", subtasks {result['subtasks']:.2f}"
    log(f"{name}: success {100 * result['success']:.1f} %{subtasks}, train {train_s / 60:.1f} min")
    return result


def checkpoint_score(ckpt: Path, env: str, scored: Path, message: str | None, args) -> dict:
    """lerobot-eval's `overall` metrics of a saved checkpoint, kept in `scored`: a checkpoint never changes once
    written, so a score already there is reused."""
    if (scored / "eval_info.json").is_file():
        return json.loads((scored / "eval_info.json").read_text())["overall"]
    if message:
        log(message)
    return evaluate(ckpt, env, args.eval_episodes, args.eval_seed, scored, "benchmark",
                    eval_env_args(camera_size(args), args.perturb), videos=args.observations == "camera")


def learning_curve(run_dir: Path, env: str, name: str, args) -> list[dict]:
    """lerobot-eval of every checkpoint a `--curve-every` training saved (each score cached in
    `<work>/evals/<cell>__<step>`, so a resumed cell scores only new checkpoints): [{steps, success, subtasks,
    overall}], in training order; the last entry is the finished run's."""
    curve = []
    numbered = sorted(p for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())
    for folder in numbered:
        overall = checkpoint_score(folder / "pretrained_model", env, args.work / "evals" / f"{name}__{folder.name}",
                                   f"{name}: evaluating the step-{int(folder.name)} checkpoint", args)
        curve.append({"steps": int(folder.name), "success": overall["pc_success"] / 100.0,
                      "subtasks": overall["avg_sum_reward"] if env in SUBTASK_ENVS else None, "overall": overall})
    return curve


# A curve has reached its plateau at the first checkpoint within this much of the curve's best value: 5 success
# points (under the ~7-point standard error of 50 episodes at 50 %, so a later "best" that is only noise above
# an earlier checkpoint still counts that earlier one as the plateau), or a tenth of a subtask (kitchen, maze).
PLATEAU_SUCCESS_TOLERANCE = 0.05
PLATEAU_SUBTASK_TOLERANCE = 0.1


def plateau_step(curve: list[dict], env: str) -> int:
    """The first checkpoint step whose score is within tolerance of the curve's best: subtasks where the env
    counts them (success is near 0 on kitchen), else success."""
    key, tolerance = (("subtasks", PLATEAU_SUBTASK_TOLERANCE) if env in SUBTASK_ENVS
                      else ("success", PLATEAU_SUCCESS_TOLERANCE))
    best = max(p[key] for p in curve)
    return next(p["steps"] for p in curve if p[key] >= best - tolerance)


def option_gail(start: Path, env: str, name: str, run_dir: Path, args) -> dict:
    """`casil-option-gail` from the H-BC checkpoint `start` in the evaluation env (resumed if interrupted, in
    `<run_dir>/option_gail`), and lerobot-eval of each of its checkpoints: {checkpoint, overall (the last one's
    metrics), env_steps, option_gail_s, curve}."""
    out = run_dir / "option_gail"
    env_args = [f"--env.type=casil_{env}", *eval_env_args(camera_size(args), args.perturb)]
    every = max(1, args.option_gail_env_steps // 5)
    log(f"{name}: Option-GAIL for {args.option_gail_env_steps} env steps")
    t0 = time.perf_counter()
    resume = ["--resume"] if (out / "checkpoints" / "last" / "training_state.pt").is_file() else []
    run_cli([str(BIN / "casil-option-gail"), f"--policy.path={start}", f"--output_dir={out}", *env_args,
             f"--env-steps={args.option_gail_env_steps}", f"--save-every={every}",
             f"--steps-per-iteration={min(2048, args.option_gail_env_steps)}", *resume],
            args.work / "logs" / f"{name}.option_gail.log", "benchmark")  # fmt: skip
    seconds = time.perf_counter() - t0
    curve = []
    starts = [(0, start)] + [(int(p.name), p / "pretrained_model")  # the H-BC start, then every checkpoint
                             for p in sorted((out / "checkpoints").iterdir()) if p.name.isdigit()]  # fmt: skip
    for steps, ckpt in starts:
        overall = checkpoint_score(ckpt, env, args.work / "evals" / f"{name}__{steps:09d}", None, args)
        curve.append({"env_steps": steps, "success": overall["pc_success"] / 100.0})
    progress = [json.loads(line) for line in (out / "progress.jsonl").read_text().splitlines()]
    return {"checkpoint": str(out / "checkpoints" / "last" / "pretrained_model"), "overall": overall,
            "env_steps": progress[-1]["env_steps"],
            "option_gail_s": progress[-1]["wall_s"], "option_gail_call_s": seconds, "curve": curve}


def curve_point(steps: int, scores: list[dict]) -> dict:
    """One point of a curve: mean and std over seeds of `scores` (each with success and subtasks)."""
    success = np.array([p["success"] for p in scores])
    sub = None if scores[0]["subtasks"] is None else np.array([p["subtasks"] for p in scores])
    return {"steps": steps, "seeds": len(scores), "success": float(success.mean()),
            "success_std": float(success.std()), "subtasks": None if sub is None else float(sub.mean()),
            "subtasks_std": None if sub is None else float(sub.std())}


def mean_curve(group: list[dict], env: str) -> dict:
    """{training_curve, plateau_step} averaged over a row's seeds (at the steps every seed's curve has), or {}."""
    if not all("training_curve" in c for c in group):
        return {}
    steps = sorted(set.intersection(*({p["steps"] for p in c["training_curve"]} for c in group)))
    curve = [curve_point(step, [next(p for p in c["training_curve"] if p["steps"] == step) for c in group])
             for step in steps]
    return {"training_curve": curve, "plateau_step": plateau_step(curve, env)}


def budget_curve(cells: list[dict], env: str) -> dict:
    """{budget_curve, plateau_budget} of one row's cells at several `--steps` budgets (mean +- std over the
    seeds run at each budget), or {} with a single budget."""
    budgets = sorted({c["steps"] for c in cells})
    if len(budgets) < 2:
        return {}
    curve = [curve_point(steps, [c for c in cells if c["steps"] == steps]) for steps in budgets]
    return {"budget_curve": curve, "plateau_budget": plateau_step(curve, env)}


def row_label(row: dict) -> str:
    """A table row's name: the method's label, and its learning rate where `--lr` set one."""
    lr = row.get("lr")
    return METHODS[row["method"]][0] + ("" if lr is None else f", lr {lr:g}")


def summarize(cells: list[dict], args) -> dict:
    """One row per (method, learning rate, env, demos): the largest budget's cells, mean +- std over seeds, and
    the curves. Cells made before `--lr` existed have no "lr": the config's rate."""
    by_row = {}
    for c in cells:
        by_row.setdefault((c["method"], c.get("lr"), c["env"], c["demos"]), []).append(c)
    table = {}
    for key, group in by_row.items():
        largest = max(c["steps"] for c in group)
        table[key] = [c for c in group if c["steps"] == largest]
    out = []
    for (method, lr, env, demos), group in sorted(table.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0, *kv[0][2:])):
        s = np.array([c["success"] for c in group])
        sub = np.array([np.nan if c["subtasks"] is None else c["subtasks"] for c in group], dtype=float)
        out.append({"method": method, "lr": lr, "env": env, "demos": demos, "seeds": len(group),
                    "success_mean": float(s.mean()), "success_std": float(s.std()),
                    "subtasks_mean": None if np.isnan(sub).any() else float(sub.mean()),
                    "subtasks_std": None if np.isnan(sub).any() else float(sub.std()),
                    "train_min_mean": float(np.mean([c["train_s"] for c in group]) / 60),
                    "eval_min_mean": float(np.mean([c["eval_s"] for c in group]) / 60),
                    # cells cached before these were recorded have none
                    **{key: float(np.mean(v)) for key in ("samples_per_s", "data_share", "train_peak_rss_mb")
                       if len(v := [c[key] for c in group if key in c]) == len(group)},
                    **mean_curve(group, env), **budget_curve(by_row[(method, lr, env, demos)], env)})
    return out


PLATEAU_RULE = (f"the first point (checkpoint or budget) within {100 * PLATEAU_SUCCESS_TOLERANCE:.0f} points "
                f"(fetch) or {PLATEAU_SUBTASK_TOLERANCE} subtasks (kitchen, maze) of the curve's best")


def curve_table(rows: list[dict], key: str = "training_curve") -> list[str]:
    """Learning curves (`training_curve`: mean over seeds at each saved checkpoint) or success by training
    budget (`budget_curve`: separate runs), with each row's plateau."""
    if key == "training_curve":
        head = ("Learning curves (`--curve-every`): success % (subtasks of 4) at each saved checkpoint of one run, "
                f"mean over seeds; plateau: {PLATEAU_RULE}.")
        plateau = "plateau_step"
    else:
        head = ("Success % (subtasks of 4) by training budget (`--steps` with several values: one run per budget, "
                f"its learning-rate schedule decayed to its own end), mean over seeds; plateau: {PLATEAU_RULE}.")
        plateau = "plateau_budget"
    lines = ["", head, "", f"| method | env | demos | seeds | {plateau.replace('_', ' ')} | curve (steps: score) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        if key not in r:
            continue
        points = "; ".join(f"{p['steps']}: {100 * p['success']:.0f}" + ("" if p["subtasks"] is None else
                           f" ({p['subtasks']:.2f})") for p in r[key])  # fmt: skip
        lines.append(f"| {row_label(r)} | {r['env']} | {r['demos']} | {r['seeds']} | "
                     f"{r[plateau]} | {points} |")
    return lines


def plot_curves(rows: list[dict], path: Path, key: str = "training_curve") -> None:
    """One panel per (env, demos): each method's mean score over seeds against training steps, +- std
    (`key`: the checkpoints of one run, or the separate runs of each budget)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r["env"], r["demos"]) for r in rows if key in r})
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False)
    for ax, (env, demos) in zip(axes[0], panels, strict=True):
        subtasks = env in SUBTASK_ENVS
        for r in rows:
            if key not in r or (r["env"], r["demos"]) != (env, demos):
                continue
            curve = r[key]
            x = [p["steps"] for p in curve]
            y = np.array([p["subtasks"] if subtasks else 100 * p["success"] for p in curve])
            err = np.array([p["subtasks_std"] if subtasks else 100 * p["success_std"] for p in curve])
            ax.plot(x, y, marker="o", label=row_label(r))
            ax.fill_between(x, y - err, y + err, alpha=0.15)
        ax.set_title(f"{env}, {demos} demos")
        ax.set_xlabel("training steps" if key == "training_curve" else "training budget (steps, one run each)")
        ax.set_ylabel("subtasks completed (of 4)" if subtasks else "success (%)")
    axes[0, -1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def import_cells(paths: list[Path], work: Path) -> int:
    """Write the cells of earlier runs' results.json files into `<work>/cells/` where none is cached yet; the
    number written. A cell already there wins, so an import never overwrites a result of this work folder."""
    written = 0
    for path in paths:
        try:
            cells = json.loads(Path(path).read_text())["cells"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise SystemExit(f"benchmark: --import-cells {path}: not a benchmark results.json with its cells "
                             f"({type(e).__name__}: {e}); results.json files written before cells were kept "
                             "have none to import") from None
        for name, cell in cells.items():
            target = work / "cells" / f"{name}.json"
            if target.is_file():
                continue
            write_cell(target, cell)
            written += 1
    return written


def write_outputs(rows: list[dict], args, cells: dict[str, dict] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    args.out.mkdir(parents=True, exist_ok=True)
    machine = f"{platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}"
    meta = {"steps": args.steps, "budgets": args.budgets, "eval_episodes": args.eval_episodes,
            "eval_seed": args.eval_seed, "seeds": args.seeds, "machine": machine, "preset": args.preset,
            "observations": args.observations, "image_size": camera_size(args),
            "perturbation": EVAL_PERTURBATION if args.perturb else None}
    (args.out / "results.json").write_text(json.dumps({**meta, "rows": rows, "cells": cells or {}}, indent=2))
    envs = [e for e in ENVS if any(r["env"] == e for r in rows)]
    demos = sorted({r["demos"] for r in rows})
    cols = [(e, d) for e in envs for d in demos]
    get = {(r["method"], r.get("lr"), r["env"], r["demos"]): r for r in rows}
    observed = ("state observations (robot + objects)" if args.observations == "state" else
                f"one {args.image_size}x{args.image_size} camera (MP4 video feature) + the robot's own state")
    perturbed = (f"evaluated with action noise {EVAL_PERTURBATION['action_noise']} and push probability "
                 f"{EVAL_PERTURBATION['push_prob']}" if args.perturb else "evaluated unperturbed")
    budgets = f" (the largest of the budgets {args.budgets})" if len(args.budgets) > 1 else ""
    lines = [
        f"Success rate (%) over {args.eval_episodes} evaluation episodes (lerobot-eval seeds from {args.eval_seed}), "
        f"mean +- std over seeds; {args.steps} training steps at batch 32 for every method{budgets}; {observed}; "
        f"{perturbed}; "
        f"{machine}. Kitchen and maze cells also give the mean subtasks completed (of 4). "
        f"Made by `benchmarks/benchmark.py {' '.join(args.argv)}`.",
        "",
        "| method | " + " | ".join(f"{e}, {d} demos" for e, d in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    # one row per method and learning rate, in METHODS' order, the config's rate (None) first
    variants = sorted({(r["method"], r.get("lr")) for r in rows}, key=lambda v: (list(METHODS).index(v[0]), v[1] or 0))
    for m, lr in variants:
        cells = []
        for e, d in cols:
            r = get.get((m, lr, e, d))
            if r is None:
                cells.append("-")
                continue
            txt = f"{100 * r['success_mean']:.1f} +- {100 * r['success_std']:.1f}"
            if r["subtasks_mean"] is not None:
                txt += f" ({r['subtasks_mean']:.2f})"
            cells.append(txt)
        lines.append(f"| {row_label({'method': m, 'lr': lr})} | " + " | ".join(cells) + " |")
    for m in NOT_RUN:
        lines.append(f"| {m} | " + " | ".join("not run" for _ in cols) + " |")
    lines += ["", "Cost per cell (mean over seeds): training samples/s and data share of a step (lerobot-train's "
              "log, its first line left out), wall minutes of training and of evaluation, the training run's "
              "peak RSS.", "", "| method | env | demos | samples/s | data share | train min | eval min | peak RSS (MB) |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        cost = [f"{r['samples_per_s']:.0f}" if "samples_per_s" in r else "-",
                f"{100 * r['data_share']:.0f} %" if "data_share" in r else "-",
                f"{r['train_min_mean']:.1f}", f"{r['eval_min_mean']:.1f}",
                f"{r['train_peak_rss_mb']:.0f}" if "train_peak_rss_mb" in r else "-"]
        lines.append(f"| {row_label(r)} | {r['env']} | {r['demos']} | " + " | ".join(cost) + " |")
    if any("training_curve" in r for r in rows):
        lines += curve_table(rows)
        plot_curves(rows, args.out / "learning_curves.png")
    if any("budget_curve" in r for r in rows):
        lines += curve_table(rows, "budget_curve")
        plot_curves(rows, args.out / "budget_curves.png", "budget_curve")
    (args.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    fig, axes = plt.subplots(1, len(envs), figsize=(4.2 * len(envs), 3.4), squeeze=False)
    for ax, e in zip(axes[0], envs, strict=True):
        for m, lr in variants:
            pts = [(d, get[(m, lr, e, d)]) for d in demos if (m, lr, e, d) in get]
            if not pts:
                continue
            x = [d for d, _ in pts]
            y = np.array([100 * r["success_mean"] for _, r in pts])
            err = np.array([100 * r["success_std"] for _, r in pts])
            ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=row_label({"method": m, "lr": lr}))
        ax.set_title(e)
        ax.set_xlabel("demonstrations")
        ax.set_ylabel("success (%)")
        ax.set_ylim(-5, 105)
        ax.set_xticks(demos)
    axes[0, -1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out / "success_vs_demos.png", dpi=120)
    plt.close(fig)
    log(f"wrote {args.out / 'results.md'}, results.json, success_vs_demos.png")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", choices=sorted(PRESETS), default=None, help="defaults for the options below")
    p.add_argument("--methods", nargs="+", choices=sorted(METHODS))
    p.add_argument("--envs", nargs="+", choices=ENVS)
    p.add_argument("--demos", nargs="+", type=int)
    p.add_argument("--seeds", type=int, help="training seeds per cell (1000, 1001, ...)")
    p.add_argument("--steps", type=int, nargs="+",
                   help="training steps, the same for every method; several values: one run per budget")
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--eval-seed", type=int, default=1000)
    p.add_argument("--work", type=Path, default=Path("outputs/benchmark"))
    p.add_argument("--out", type=Path, default=Path("results/benchmark"))
    p.add_argument("--keep-checkpoints", action="store_true",
                   help="keep each run's checkpoints (a later --eval-episodes N of the same grid then only evaluates)")
    p.add_argument("--observations", choices=["state", "camera"], default="state",
                   help="state: robot + object state; camera: one video camera + the robot's own state")
    p.add_argument("--image-size", type=int, default=64, help="camera pixels (square), with --observations camera")
    p.add_argument("--perturb", action="store_true", help="evaluate with action noise and random pushes")
    p.add_argument("--curve-every", type=int, default=0,
                   help="save a checkpoint every N training steps and score each with lerobot-eval: a learning "
                        "curve per cell (learning_curves.png, the plateau step in results.md); 0: only the last")
    p.add_argument("--lr", type=float, nargs="+", default=None, metavar="LR",
                   help="peak learning rates (--policy.optimizer_lr), one cell per value and method; default: "
                        "each method's config")
    p.add_argument("--option-gail-env-steps", type=int, default=100_000,
                   help="online env steps of the option_gail method (after its H-BC training)")
    p.add_argument("--import-cells", type=Path, nargs="+", default=[], metavar="RESULTS_JSON",
                   help="finished cells from earlier runs' results.json (another machine's, a deleted work folder): "
                        "copied into <work>/cells where missing, so those cells are not trained again")
    args = p.parse_args(argv)
    if args.curve_every < 0:
        p.error("--curve-every must be >= 0")
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what made the tables, written beside them
    quiet_library_output(log)
    defaults = PRESETS[args.preset or "quick"]
    for key, value in defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    budgets = sorted(set(args.steps if isinstance(args.steps, list) else [args.steps]))
    if budgets[0] < 1:
        p.error("--steps must be >= 1")
    if args.curve_every and len(budgets) > 1:
        p.error("--curve-every scores the checkpoints of one run; give it a single --steps")
    if args.lr is not None and min(args.lr) <= 0:
        p.error("--lr values must be > 0")
    rates = sorted(set(args.lr)) if args.lr is not None else [None]
    args.budgets, args.steps = budgets, budgets[-1]  # the tables' headline budget is the largest
    # Smallest budget first: a stopped grid leaves every method's cheap runs rather than one method's long one.
    grid = [(b, m, lr, e, d, s) for b in budgets for e in args.envs for d in args.demos for m in args.methods
            for lr in rates for s in range(args.seeds)]
    lrs = "" if args.lr is None else f" x learning rates {rates}"
    log(f"{len(grid)} cells: methods {args.methods}{lrs} x envs {args.envs} x demos {args.demos} x {args.seeds} "
        f"seed(s) x budgets {budgets} steps, {args.eval_episodes} eval episodes; work folder {args.work}")
    if args.import_cells:
        log(f"imported {import_cells(args.import_cells, args.work)} cells into {args.work / 'cells'}")
    cells = {}
    for i, (b, m, lr, e, d, s) in enumerate(grid):
        log(f"cell {i + 1}/{len(grid)}")
        cell_args = argparse.Namespace(**{**vars(args), "steps": b, "lr": lr})
        cells[cell_name(m, e, d, 1000 + s, cell_args)] = run_cell(m, e, d, 1000 + s, cell_args)
    write_outputs(summarize(list(cells.values()), args), args, cells)


if __name__ == "__main__":
    main()
