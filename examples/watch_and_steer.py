"""Run a CasIL checkpoint on its env, print the skill it is executing, then command another skill order.

    .venv/bin/python examples/watch_and_steer.py --policy.path outputs/examples/casil --env casil_fetch

Episode 1: the cognition generator decides. Episode 2: `set_skill_order` commands the prior's skills in reverse
order from the first step (the low level still decides when each one ends). Each skill switch is printed.
"""

import argparse
import os
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot.envs.configs import EnvConfig
from lerobot.envs.utils import preprocess_observation
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

import lerobot_casil  # noqa: F401  (registers the casil policy and env types)


def run_episode(policy, preprocess, postprocess, env, seed: int, max_steps: int, skill_order=None) -> None:
    obs, _ = env.reset(seed=seed)
    policy.reset()  # forget the previous episode's skills and commands
    if skill_order:
        policy.set_skill_order(skill_order)  # indices into the prior (texts work too)
    last, done, step = None, False, 0
    while not done and step < max_steps:
        batch = preprocess({**preprocess_observation({k: v[None] for k, v in obs.items()}), "task": [env.task]})
        action = postprocess(policy.select_action(batch))
        if policy.current_skill != last:
            last = policy.current_skill
            print(f"  step {step:3d}: {last}")
        obs, _, terminated, truncated, info = env.step(action.numpy()[0])
        done, step = terminated or truncated, step + 1
    print(f"  -> success {bool(info.get('is_success', False))} after {step} steps")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy.path", dest="policy_path", type=Path, required=True, help="CasIL checkpoint folder")
    p.add_argument("--env", default="casil_fetch", help="env type: casil_fetch, casil_kitchen or casil_maze")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--max-steps", type=int, default=500)
    args = p.parse_args(argv)

    policy = get_policy_class("casil").from_pretrained(args.policy_path)
    policy.eval()
    preprocess, postprocess = make_pre_post_processors(policy.config, pretrained_path=str(args.policy_path))
    env = EnvConfig.get_choice_class(args.env)().make_one()
    try:
        priors = policy.config.task_priors[env.task]
        print(f"task: {env.task}\nits skills: {priors}")
        print("episode 1, the generator decides:")
        run_episode(policy, preprocess, postprocess, env, args.seed, args.max_steps)

        order = list(range(len(priors)))[::-1]
        print(f"episode 2, commanded order {order}:")
        run_episode(policy, preprocess, postprocess, env, args.seed + 1, args.max_steps, skill_order=order)
    finally:
        env.close()


if __name__ == "__main__":
    main()
