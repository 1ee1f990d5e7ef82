"""How fetch episodes fail under the benchmark's perturbation: one row per checkpoint (any policy type).

    .venv/bin/python benchmarks/fetch_failure_report.py \\
        --checkpoints casil=outputs/termination/runs/<casil cell>/checkpoints/last/pretrained_model \\
                      bc=outputs/diag_bench/runs/<bc cell>/checkpoints/last/pretrained_model --episodes 50

Each checkpoint runs the same episodes (seeds from `--seed`, lerobot-eval's 1000) in `FetchPickPlaceEnv` with
the benchmark's perturbation (action noise and random pushes, `EVAL_PERTURBATION`), greedy actions as
lerobot-eval runs them. Every episode is classed by where the block ended up:

    success            held at the target for the env's hold_steps
    dropped            the block ended away from the gripper (never grasped, or knocked out of it)
    reached, drifted   carried to within 5 cm of the target at some step, then away from it again
    never reached      held in the gripper, but never brought within 5 cm of the target

and counted apart for episodes with and without a push, so failures that the action noise alone causes show.
Writes `<out>/results.json` (per episode: seed, success, push steps, class, skill switches for CasIL) and
`<out>/results.md`.
"""

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

CLASSES = ("success", "dropped", "reached, drifted", "never reached")
NEAR = 0.05  # metres: the env's own success distance


def run_checkpoint(name: str, path: Path, episodes: int, seed: int) -> list[dict]:
    import torch
    from lerobot.configs import PreTrainedConfig
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_casil  # noqa: F401  (registers the policy types)
    from lerobot_casil.bench.envs.fetch import FetchPickPlaceEnv
    from lerobot_casil.bench.runs import EVAL_PERTURBATION

    config = PreTrainedConfig.from_pretrained(path)
    policy = get_policy_class(config.type).from_pretrained(path)
    policy.config.device = "cpu"
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(path))
    env = FetchPickPlaceEnv(obs_type="state", **EVAL_PERTURBATION)
    perturb, pushes = env.perturb, []

    def recording_perturb(action, pushed_dims):  # peek at the env's push draw without consuming it
        state = env._rng.bit_generator.state
        if env._rng.random() < env.push_prob:
            pushes.append(env._steps)
        env._rng.bit_generator.state = state
        return perturb(action, pushed_dims)

    env.perturb = recording_perturb
    records = []
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        policy.reset()
        pushes.clear()
        to_goal, to_gripper, skills, done = [], [], [], False
        while not done:
            with torch.inference_mode():
                batch = pre({**preprocess_observation({k: v[None] for k, v in obs.items()}), "task": [env.task]})
                action = post(policy.select_action(batch)).numpy()[0]
            if hasattr(policy, "current_skills"):
                skills.append(policy.current_skills()[0]["position"])
            raw = env.raw_obs["observation"]
            to_goal.append(float(np.linalg.norm(raw[3:6] - env.raw_obs["desired_goal"])))
            to_gripper.append(float(np.linalg.norm(raw[3:6] - raw[0:3])))
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        success = bool(info["is_success"])
        kind = ("success" if success else "dropped" if to_gripper[-1] > NEAR
                else "reached, drifted" if min(to_goal) < NEAR else "never reached")  # fmt: skip
        records.append({"seed": seed + i, "success": success, "steps": len(to_goal), "pushes": list(pushes),
                        "class": kind, "final_distance_to_target": to_goal[-1],
                        "skill_starts": [t for t in range(len(skills)) if t == 0 or skills[t] != skills[t - 1]]})
        print(f"[fetch-failures] {name} episode {i + 1}/{episodes}: {kind}, pushes at steps {pushes}", flush=True)
    env.close()
    return records


def markdown(rows: dict, args) -> str:
    lines = [f"Fetch episodes under the benchmark's perturbation, {args.episodes} per checkpoint (seeds from "
             f"{args.seed}), classed by where the block ended up. Made by `benchmarks/fetch_failure_report.py "
             f"--checkpoints {' '.join(args.checkpoints)} --episodes {args.episodes}`.", "",
             "| policy | episodes with a push | success with a push | episodes without | success without | "
             + " | ".join(CLASSES) + " |", "|---|---|---|---|---|" + "---|" * len(CLASSES)]
    for name, records in rows.items():
        pushed = [r for r in records if r["pushes"]]
        calm = [r for r in records if not r["pushes"]]
        counts = Counter(r["class"] for r in records)
        lines.append(f"| {name} | {len(pushed)} | {sum(r['success'] for r in pushed)} | {len(calm)} | "
                     f"{sum(r['success'] for r in calm)} | " + " | ".join(str(counts[c]) for c in CLASSES) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoints", nargs="+", required=True, help="name=checkpoint folder (pretrained_model)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--out", type=Path, default=Path("results/fetch_failures"))
    args = p.parse_args(argv)
    checkpoints = dict(c.split("=", 1) for c in args.checkpoints)
    for name, path in checkpoints.items():
        if not (Path(path) / "config.json").is_file():
            raise SystemExit(f"{name}: {path} is not a policy checkpoint folder (no config.json); pass the "
                             "pretrained_model folder of a run kept with --keep-checkpoints.")
    rows = {name: run_checkpoint(name, Path(path), args.episodes, args.seed) for name, path in checkpoints.items()}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"episodes": rows, "seed": args.seed}, indent=2))
    (args.out / "results.md").write_text(markdown(rows, args))
    print((args.out / "results.md").read_text())


if __name__ == "__main__":
    main()
