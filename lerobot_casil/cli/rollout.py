"""`casil-rollout`: evaluation rollouts of a CasIL checkpoint that show and steer its skills (see `lerobot_casil.bench.rollouts`)."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from lerobot_casil.bench.rollouts import ENV_CONFIGS, followed_order, load_policy, run_episode

def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="casil-rollout", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy.path", dest="policy_path", type=Path, required=True, help="CasIL checkpoint folder")
    p.add_argument("--env", choices=sorted(ENV_CONFIGS), required=True)
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=1000, help="first evaluation seed (lerobot-eval's default)")
    p.add_argument("--skill-order", nargs="*", default=[], help="commanded skills, texts or 0-based indices")
    p.add_argument("--out", type=Path, required=True, help="output folder (created; existing files are replaced)")
    p.add_argument("--no-video", action="store_true", help="write the JSON files only")
    p.add_argument("--video-size", type=int, default=256, help="rendered frame size for state-only policies")
    p.add_argument("--episode-length", type=int, default=None, help="the env's step limit (default: the env's own)")
    p.add_argument("--order", default="", help="kitchen only: the commanded subtask order as digits, e.g. 2013 (the "
                                               "env's task string says it; see casil_kitchen's `order`)")
    p.add_argument("--extra-priors-path", type=Path, default=None,
                   help="prior files with '# task:' headers of tasks the checkpoint was not trained on (as "
                        "lerobot-eval's --policy.extra_priors_path)")
    p.add_argument("--termination-threshold", type=float, default=None,
                   help="end a skill when the low level predicts fewer steps left than this (default: the "
                        "checkpoint's termination_threshold)")
    p.add_argument("--stall-patience", type=float, default=None,
                   help="set the checkpoint's stall_patience (past its predicted duration H a skill ends once its "
                        "steps-left estimate has not fallen for this fraction of H; 0: off)")
    p.add_argument("--recognise-when-lost", action="store_true",
                   help="set the checkpoint's recognise_when_lost (re-recognise the skill from the state when the "
                        "chain is used up or a skill overran)")
    p.add_argument("--action-noise", type=float, default=0.0,
                   help="std of Gaussian noise added to every action (the benchmark's --perturb uses 0.1)")
    p.add_argument("--push-prob", type=float, default=0.0,
                   help="per-step probability of a random push (the benchmark's --perturb uses 0.02)")
    args = p.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")

    from lerobot.envs.configs import EnvConfig

    import lerobot_casil.bench.envs.configs  # noqa: F401  (registers the env types)

    if not (args.policy_path / "config.json").is_file():
        raise SystemExit(f"casil-rollout: {args.policy_path} has no config.json; give a saved checkpoint folder.")
    if args.episodes < 1:
        raise SystemExit("casil-rollout: --episodes must be >= 1")
    if args.episode_length is not None and args.episode_length < 1:
        raise SystemExit("casil-rollout: --episode-length must be >= 1")
    if args.order and args.env != "kitchen":
        raise SystemExit(f"casil-rollout: --order is for kitchen (the only env whose subtasks can be done in any "
                         f"order), not {args.env}")
    if args.termination_threshold is not None and args.termination_threshold < 0:
        raise SystemExit("casil-rollout: --termination-threshold must be >= 0")
    if args.stall_patience is not None and args.stall_patience < 0:
        raise SystemExit("casil-rollout: --stall-patience must be >= 0 (0: off)")
    policy, pre, post = load_policy(args.policy_path)
    policy.eval()
    if args.extra_priors_path is not None:
        from lerobot_casil.priors import read_priors_without_dataset

        new_tasks = {t: s for t, s in read_priors_without_dataset(args.extra_priors_path).items() if t not in policy.tasks}
        if new_tasks:
            policy.add_tasks(new_tasks)
    if args.termination_threshold is not None:
        policy.config.termination_threshold = args.termination_threshold
    if args.recognise_when_lost:
        policy.config.recognise_when_lost = True
    if args.stall_patience is not None:
        policy.config.stall_patience = args.stall_patience
    image_keys = list(policy.config.image_features)
    sees_objects = policy.config.env_state_feature is not None  # else: a camera + robot-state-only policy
    env_cfg = EnvConfig.get_choice_class(ENV_CONFIGS[args.env])(
        obs_type=("pixels_agent_pos" if sees_objects else "pixels_robot_state") if image_keys else "state",
        image_size=policy.config.image_features[image_keys[0]].shape[-1] if image_keys else args.video_size,
        **({} if args.episode_length is None else {"episode_length": args.episode_length}),
        action_noise=args.action_noise, push_prob=args.push_prob,  # the env config checks their ranges
        **({"order": args.order} if args.order else {}),
    )
    env = env_cfg.make_one()
    # Validate the task and the commanded skills before any rollout (a clear error listing the known skills).
    # Indices are positions in the env task's prior list.
    try:
        if env.task not in policy.tasks:
            raise SystemExit(f"casil-rollout: the {args.env} env's task {env.task!r} is not one this policy was "
                             f"trained on ({policy.tasks}).")
        order_ids = [policy.resolve_skill(policy.tasks.index(env.task), s) for s in args.skill_order]
    except BaseException:
        env.close()
        raise
    prior = policy.config.task_priors[env.task]
    order_positions = [prior.index(policy.options[i]) for i in order_ids]
    args.out.mkdir(parents=True, exist_ok=True)
    records = []
    t0 = time.time()
    for i in range(args.episodes):
        record, frames = run_episode(policy, pre, post, env, args.seed + i, args.skill_order, not args.no_video)
        if args.skill_order and args.env == "kitchen":
            record["followed_commanded_subtasks"] = followed_order(record, order_positions)
        records.append(record)
        tmp = args.out / f".episode_{i}_skills.json.tmp"
        tmp.write_text(json.dumps(record, indent=2))
        tmp.replace(args.out / f"episode_{i}_skills.json")
        if frames:
            from lerobot.utils.io_utils import write_video

            write_video(str(args.out / f"episode_{i}.mp4"), frames, fps=env.metadata.get("render_fps", 25))
        print(f"[casil-rollout] episode {i + 1}/{args.episodes} seed {record['seed']}: success {record['success']}, "
              f"subtasks {record['subtasks_completed'] if record['subtasks_completed'] is not None else '-'}, skills {[s['skill_index'] for s in record['switches']]} "
              f"({time.time() - t0:.0f} s)", flush=True)
    env.close()
    summary = {
        "policy": str(args.policy_path), "env": args.env, "env_order": args.order, "task": env.task,
        "episodes": len(records), "first_seed": args.seed,
        "skill_order": args.skill_order, "skill_order_positions": order_positions,
        "termination_threshold": policy.config.termination_threshold,
        "recognise_when_lost": policy.config.recognise_when_lost,
        "stall_patience": policy.config.stall_patience,
        "action_noise": args.action_noise, "push_prob": args.push_prob,
        "success_rate": float(np.mean([r["success"] for r in records])),
        # skill choices (the episode's first included) that took the prior's next slot given the chain so far
        "decisions": int(sum(r["decisions"] for r in records)),
        "next_slot_decisions": int(sum(r["next_slot_decisions"] for r in records)),
        # the same over choices made with every earlier skill's subtask done (kitchen and maze)
        "on_track_decisions": int(sum(r["on_track_decisions"] for r in records)),
        "on_track_next_slot_decisions": int(sum(r["on_track_next_slot_decisions"] for r in records)),
    }
    if records[0]["subtasks_completed"] is not None:  # kitchen and maze count subtasks; fetch does not
        summary["mean_subtasks_completed"] = float(np.mean([r["subtasks_completed"] for r in records]))
    if "followed_commanded_subtasks" in records[0]:
        summary["mean_followed_commanded_subtasks"] = float(np.mean([r["followed_commanded_subtasks"] for r in records]))
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    md = ["| env | commanded order | episodes | success | mean subtasks | mean subtasks done in the commanded order |",
          "|---|---|---|---|---|---|",
          f"| {args.env} | {order_positions or 'generator'} | {len(records)} | {100 * summary['success_rate']:.1f} % "
          f"| {summary.get('mean_subtasks_completed', '-')} | {summary.get('mean_followed_commanded_subtasks', '-')} |"]
    (args.out / "summary.md").write_text("\n".join(md) + "\n")
    print(f"[casil-rollout] wrote {args.out} (summary.json, summary.md, per-episode JSON"
          f"{'' if args.no_video else ' and videos'})")


if __name__ == "__main__":
    main()
