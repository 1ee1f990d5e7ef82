"""`casil-option-gail`: improve an H-BC checkpoint online by Option-GAIL (see `lerobot_casil.option_gail`).

    casil-option-gail --policy.path outputs/train/hbc/checkpoints/last/pretrained_model \\
        --env.type=casil_fetch --env.push_prob=0.02 --env.action_noise=0.1 \\
        --env-steps 200000 --output_dir outputs/option_gail/fetch
    casil-option-gail ... --output_dir outputs/option_gail/fetch --resume      # after an interruption

The demos are the dataset the H-BC checkpoint was trained on (its train_config.json) unless `--dataset.root`
is given. Every `--env.*` option is the env config's, as for `lerobot-eval`. Checkpoints are ordinary `hbc`
checkpoints: `lerobot-eval --policy.path <output_dir>/checkpoints/last/pretrained_model --env.type=...`.
"""

import argparse
import os
import sys
from pathlib import Path


def parse(argv: list[str]):
    from lerobot_casil.option_gail.ppo import PPOSettings
    from lerobot_casil.option_gail.trainer import OptionGAILConfig

    p = argparse.ArgumentParser(prog="casil-option-gail", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy.path", dest="policy_path", type=Path, required=True, help="H-BC checkpoint folder")
    p.add_argument("--output_dir", type=Path, required=True)
    p.add_argument("--dataset.root", dest="dataset_root", type=Path, default=None)
    p.add_argument("--dataset.repo_id", dest="dataset_repo_id", default=None)
    defaults = OptionGAILConfig(policy_path=Path("."), output_dir=Path("."))
    for name in ("env_steps", "num_envs", "steps_per_iteration", "save_every", "discriminator_epochs",
                 "discriminator_batch_size", "critic_warmup_iterations", "seed"):  # fmt: skip
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, type=int, default=getattr(defaults, name))
    for name in ("policy_lr", "critic_lr", "discriminator_lr"):
        p.add_argument(f"--{name.replace('_', '-')}", dest=name, type=float, default=getattr(defaults, name))
    for name, value in vars(PPOSettings()).items():
        p.add_argument(f"--ppo.{name}", dest=f"ppo_{name}", type=type(value), default=value)
    p.add_argument("--no-absorbing-end", dest="absorbing_end", action="store_false",
                   help="nothing follows an episode's end (no absorbing state; how runs were made before the option)")
    p.add_argument("--no-std-from-demos", dest="std_from_demos", action="store_false",
                   help="sample with H-BC's own action std instead of its maximum-likelihood value on the demos")
    p.add_argument("--resume", action="store_true", help="continue from <output_dir>/checkpoints/last")
    env_args = [a for a in argv if a.startswith("--env.")]
    args = p.parse_args([a for a in argv if not a.startswith("--env.")])
    ppo = PPOSettings(**{name: getattr(args, f"ppo_{name}") for name in vars(PPOSettings())})
    fields = {k: v for k, v in vars(args).items() if not k.startswith("ppo_")}
    return OptionGAILConfig(**fields, env=parse_env(env_args), ppo=ppo)


def parse_env(env_args: list[str]):
    """The `--env.*` options as a LeRobot EnvConfig, parsed by draccus as lerobot-eval parses them."""
    from dataclasses import dataclass

    import draccus
    from lerobot.envs.configs import EnvConfig

    import lerobot_policy_casil  # noqa: F401  (registers the plugin's policy and env types, as LeRobot would)

    @dataclass
    class EnvArgs:  # a field of choice type, as in lerobot-eval's config, gives the --env.type=... syntax
        env: EnvConfig

    if not any(a.startswith("--env.type") for a in env_args):
        raise SystemExit("casil-option-gail: pass --env.type (e.g. --env.type=casil_fetch).")
    return draccus.parse(config_class=EnvArgs, args=env_args).env


def main(argv: list[str] | None = None) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from lerobot_casil.option_gail.trainer import OptionGAILError, train

    try:
        cfg = parse(list(sys.argv[1:] if argv is None else argv))
        last = train(cfg, log=lambda msg: print(f"[casil-option-gail] {msg}", flush=True))
    except OptionGAILError as e:
        raise SystemExit(f"casil-option-gail: {e}") from e
    print(f"[casil-option-gail] done: {last / 'pretrained_model'}")


if __name__ == "__main__":
    main()
