"""The Option-GAIL loop: sample the policy in the env, re-infer the demos' options, update the discriminator, then
hierarchical PPO on its reward; checkpoints that `lerobot-eval` loads, and `resume`.

One iteration:
    1. episodes in the env (one batch of `num_envs` at a time) until `steps_per_iteration` env steps;
    2. the EM step: the demos' options under the current policy (`options.demo_steps`);
    3. the discriminator: `discriminator_epochs` passes of minibatches, policy steps against demo steps;
    4. the reward r = -log sigmoid(D) of every sampled step, and `ppo_update` (the critic alone for the first
       `critic_warmup_iterations`, so a pretrained policy is not pushed around by an untrained critic).
The env's own reward is never used; its success flag is only reported. With `absorbing_end` (default) an
episode the env terminates ends in an absorbing state that D scores like any step: every demo ends there (demos
are taken to end where their task is done), so does every terminated policy episode, and its reward is what
finishing is worth (see `ppo.end_values`); without it nothing follows an episode's end, which on envs that end an
episode when its task is done rewards not finishing.

Output folder (LeRobot's layout): `checkpoints/<env steps, 9 digits>/pretrained_model/` (an ordinary `hbc`
checkpoint with its processors), `checkpoints/<...>/training_state.pt` (discriminator, critic, optimizers,
counters, random state), `checkpoints/last` (a link to the newest), and `progress.jsonl` (one line per
iteration: env steps, wall time so far over resumes, sampled success, discriminator accuracy, mean reward, losses).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from lerobot_casil.option_gail.discriminator import OptionDiscriminator, with_absorbing
from lerobot_casil.option_gail.options import DemoEpisode, demo_steps, fit_action_std
from lerobot_casil.option_gail.ppo import OptionCritic, PPOSettings, ppo_update
from lerobot_casil.option_gail.rollouts import RolloutBatch, concat_batches, sample_episodes

logger = logging.getLogger(__name__)
TRAINING_STATE = "training_state.pt"


class OptionGAILError(ValueError):
    """Option-GAIL cannot start or resume; the message names the file or setting and the fix."""


@dataclass
class OptionGAILConfig:
    """Option-GAIL's settings (one dataclass, as the CLI's flags).

    Args:
        policy_path: An `hbc` checkpoint folder (`.../checkpoints/<step>/pretrained_model`) to start from.
        output_dir: Where checkpoints and progress.jsonl go.
        env: The LeRobot `EnvConfig` to roll out in (e.g. `casil_fetch`, with its perturbations).
        dataset_root / dataset_repo_id: The demos. None: the dataset the H-BC checkpoint was trained on
            (its `train_config.json`).
        env_steps: Stop after this many env steps in total (counted over resumes).
        num_envs: Sub-envs stepped together (one episode each per batch).
        steps_per_iteration: Env steps sampled before each update.
        save_every: Env steps between checkpoints (and one at the end).
        policy_lr / critic_lr / discriminator_lr: Adam learning rates. The policy's is below the Option-GAIL
            paper's 3e-4 because it starts trained (H-BC), not from scratch.
        discriminator_epochs / discriminator_batch_size: Discriminator passes over the iteration's samples.
        critic_warmup_iterations: First iterations that train the critic (and the discriminator) only.
        absorbing_end: Terminated episodes (and every demo) end in an absorbing state the discriminator scores,
            and a time limit's cut is bootstrapped by the critic. False: nothing follows any end (runs made
            before this option resume only with it False).
        std_from_demos: At a fresh start, set each option's action std to its maximum-likelihood value on the
            demos (`options.fit_action_std`) before sampling; False: H-BC's own std, which at a short training's
            checkpoint is close to the actions' whole spread.
        ppo: Hierarchical PPO settings (`PPOSettings`).
        seed: Seeds torch and the episodes (iteration i uses seeds seed + i * num_envs, ...).
        resume: Continue from `output_dir/checkpoints/last`.
    """

    policy_path: Path
    output_dir: Path
    env: object = None
    dataset_root: Path | None = None
    dataset_repo_id: str | None = None
    env_steps: int = 100_000
    num_envs: int = 8
    steps_per_iteration: int = 2048
    save_every: int = 20_000
    policy_lr: float = 1e-4
    critic_lr: float = 3e-4
    discriminator_lr: float = 3e-4
    discriminator_epochs: int = 2
    discriminator_batch_size: int = 256
    critic_warmup_iterations: int = 2
    absorbing_end: bool = True
    std_from_demos: bool = True
    ppo: PPOSettings = field(default_factory=PPOSettings)
    seed: int = 0
    resume: bool = False

    def __post_init__(self):
        for name in ("env_steps", "num_envs", "steps_per_iteration", "save_every", "discriminator_epochs",
                     "discriminator_batch_size"):  # fmt: skip
            if getattr(self, name) < 1:
                raise OptionGAILError(f"{name} must be >= 1, got {getattr(self, name)}.")
        if self.critic_warmup_iterations < 0:
            raise OptionGAILError(f"critic_warmup_iterations must be >= 0, got {self.critic_warmup_iterations}.")


def load_hbc(path: Path):
    """The H-BC policy and its processors from a checkpoint folder; a clear error for anything else."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_casil  # noqa: F401  (registers the policy types)

    path = Path(path)
    if not (path / "config.json").is_file():
        raise OptionGAILError(f"{path} is not a policy checkpoint folder (no config.json). Pass the "
                              "pretrained_model folder of an H-BC run: outputs/train/<run>/checkpoints/last/pretrained_model.")
    kind = PreTrainedConfig.from_pretrained(path).type
    if kind != "hbc":
        raise OptionGAILError(f"{path} holds a {kind!r} checkpoint; Option-GAIL starts from an H-BC one (its "
                              "option policies and option-transition policy). Train it with "
                              "`lerobot-train --config_path=configs/policy/hbc.json ...` and pass that checkpoint.")
    policy = get_policy_class("hbc").from_pretrained(path)
    policy.config.device = "cpu"
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(path))
    return policy, pre, post


def vector_obs_keys(policy) -> list[str]:
    from lerobot.configs import FeatureType

    features = policy.config.input_features or {}
    images = [k for k, f in features.items() if f.type == FeatureType.VISUAL]
    if images:
        raise OptionGAILError(f"The H-BC checkpoint reads cameras {images}; Option-GAIL here works on vector "
                              "observations (robot and object state) only. Start from a state-only H-BC run.")
    return sorted(features)


def training_dataset(cfg: OptionGAILConfig) -> tuple[str, Path | None]:
    """(repo_id, root) of the demos: the config's, else those of the checkpoint's train_config.json."""
    if cfg.dataset_root is not None or cfg.dataset_repo_id is not None:
        return cfg.dataset_repo_id or "local/option_gail_demos", cfg.dataset_root
    train_config = Path(cfg.policy_path) / "train_config.json"
    try:
        dataset = json.loads(train_config.read_text())["dataset"]
        return dataset["repo_id"], Path(dataset["root"]) if dataset.get("root") else None
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise OptionGAILError(f"Cannot tell which demos the H-BC checkpoint was trained on ({train_config}: {e}); "
                              "pass --dataset.root (and --dataset.repo_id).") from e


def load_demos(repo_id: str, root: Path | None, pre, obs_keys: list[str]) -> list[DemoEpisode]:
    """Every episode of the dataset, normalised by the policy's preprocessor."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.utils.constants import ACTION

    dataset = LeRobotDataset(repo_id, root=root)
    missing = [k for k in [*obs_keys, ACTION] if k not in dataset.meta.features]
    if missing:
        raise OptionGAILError(f"The dataset at {dataset.root} has no {missing}, which the H-BC checkpoint reads.")
    columns = dataset.hf_dataset.with_format("torch", columns=[*obs_keys, ACTION, "episode_index", "task_index"])[:]
    tasks = {int(r.task_index): t for t, r in dataset.meta.tasks.iterrows()}
    demos = []
    for ep in torch.unique(columns["episode_index"]).tolist():
        rows = columns["episode_index"] == ep
        task = tasks[int(columns["task_index"][rows][0])]
        batch = pre({**{k: columns[k][rows].float() for k in [*obs_keys, ACTION]}, "task": [task] * int(rows.sum())})
        demos.append(DemoEpisode({k: batch[k] for k in obs_keys}, batch[ACTION], task))
    return demos


def _rewards(disc: OptionDiscriminator, batch: RolloutBatch) -> torch.Tensor:
    t_len, n = batch.valid.shape
    with torch.no_grad():
        r = disc.reward(batch.obs.reshape(t_len * n, -1), batch.action.reshape(t_len * n, -1),
                        batch.prev_option.reshape(-1), batch.option.reshape(-1))  # fmt: skip
    return r.reshape(t_len, n) * batch.valid


def _policy_steps(batch: RolloutBatch, absorbing: bool = False) -> tuple[torch.Tensor, ...]:
    """The batch's valid steps (obs, action, prev_option, option); with `absorbing`, their absorbing flag and one
    absorbing row per terminated episode."""
    keep = batch.valid.reshape(-1)
    t_len, n = batch.valid.shape
    steps = (batch.obs.reshape(t_len * n, -1)[keep], batch.action.reshape(t_len * n, -1)[keep],
             batch.prev_option.reshape(-1)[keep], batch.option.reshape(-1)[keep])  # fmt: skip
    if not absorbing:
        return steps
    ends = 0 if batch.terminated is None else int(batch.terminated.sum())
    return with_absorbing(steps, ends)


def update_discriminator(disc, optimizer, policy_steps, demo, epochs: int, batch_size: int) -> float:
    """Minibatches of policy steps, each against as many random demo steps; returns the last epoch's accuracy."""
    accuracy = 0.0
    n_demo = demo[0].shape[0]
    for _ in range(epochs):
        order = torch.randperm(policy_steps[0].shape[0])
        accs = []
        for mb in order.split(batch_size):
            pick = torch.randint(n_demo, (mb.numel(),))
            loss, acc = disc.loss(tuple(x[mb] for x in policy_steps), tuple(x[pick] for x in demo))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            accs.append(acc)
        accuracy = float(np.mean(accs))
    return accuracy


class _Run:
    """Everything a checkpoint holds, built fresh or loaded for `resume`."""

    def __init__(self, cfg: OptionGAILConfig):
        start = Path(cfg.policy_path)
        last = Path(cfg.output_dir) / "checkpoints" / "last"
        state = None
        if cfg.resume:
            if not (last / TRAINING_STATE).is_file():
                raise OptionGAILError(f"--resume: no checkpoint to resume at {last} (expected {last / TRAINING_STATE}). "
                                      "Run without --resume to start, or point --output_dir at the earlier run.")
            start = last / "pretrained_model"
            state = torch.load(last / TRAINING_STATE, weights_only=False)
            saved = state.get("config", {}).get("absorbing_end", False)  # runs from before the option had none
            if saved != cfg.absorbing_end:
                flag = "--no-absorbing-end" if not saved else "no --no-absorbing-end"
                raise OptionGAILError(f"--resume: the run at {last} was made with absorbing_end={saved}; resume it "
                                      f"with {flag}, or start a new run in another --output_dir.")
        elif (Path(cfg.output_dir) / "checkpoints").exists():
            raise OptionGAILError(f"{cfg.output_dir} already holds an Option-GAIL run; pass --resume to continue it "
                                  "or another --output_dir.")
        self.policy, self.pre, self.post = load_hbc(start)
        self.policy.adopt_acting_weights()  # PPO updates (and saves) the weights the H-BC checkpoint acts with
        self.policy.eval()  # no dropout: the PPO ratios compare the same deterministic network
        self.obs_keys = vector_obs_keys(self.policy)
        obs_dim = sum(int(np.prod(self.policy.config.input_features[k].shape)) for k in self.obs_keys)
        k = self.policy.config.num_options
        action_dim = self.policy.config.action_feature.shape[0]
        self.disc = OptionDiscriminator(obs_dim, action_dim, k, absorbing=cfg.absorbing_end)
        self.critic = OptionCritic(obs_dim, k)
        self.disc_opt = torch.optim.Adam(self.disc.parameters(), lr=cfg.discriminator_lr)
        self.ppo_opt = torch.optim.Adam([{"params": self.policy.parameters(), "lr": cfg.policy_lr},
                                         {"params": self.critic.parameters(), "lr": cfg.critic_lr}])  # fmt: skip
        self.env_steps, self.iteration, self.wall_s = 0, 0, 0.0
        if state is not None:
            self.disc.load_state_dict(state["discriminator"])
            self.critic.load_state_dict(state["critic"])
            self.disc_opt.load_state_dict(state["discriminator_optimizer"])
            self.ppo_opt.load_state_dict(state["ppo_optimizer"])
            self.env_steps, self.iteration, self.wall_s = state["env_steps"], state["iteration"], state["wall_s"]
            torch.set_rng_state(state["torch_rng"])

    def save(self, cfg: OptionGAILConfig) -> Path:
        """A checkpoint at the current env step, written to a temporary folder and renamed, then `last`."""
        checkpoints = Path(cfg.output_dir) / "checkpoints"
        final = checkpoints / f"{self.env_steps:09d}"
        tmp = checkpoints / f".{final.name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        model = tmp / "pretrained_model"
        self.policy.save_pretrained(model)
        self.pre.save_pretrained(model)
        self.post.save_pretrained(model)
        torch.save({"discriminator": self.disc.state_dict(), "critic": self.critic.state_dict(),
                    "discriminator_optimizer": self.disc_opt.state_dict(), "ppo_optimizer": self.ppo_opt.state_dict(),
                    "env_steps": self.env_steps, "iteration": self.iteration, "wall_s": self.wall_s, "torch_rng": torch.get_rng_state(),
                    "config": json.loads(json.dumps(asdict(cfg), default=str))}, tmp / TRAINING_STATE)  # fmt: skip
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        link = checkpoints / "last"
        tmp_link = checkpoints / ".last.tmp"
        if tmp_link.is_symlink() or tmp_link.exists():
            tmp_link.unlink()
        tmp_link.symlink_to(final.name)
        os.replace(tmp_link, link)  # the link moves in one step: `last` is always a whole checkpoint
        return final


def _progress_lines(path: Path, up_to_env_steps: int) -> None:
    """Keep only the progress lines a resumed run has checkpointed (later ones are recomputed)."""
    if path.is_file():
        kept = [line for line in path.read_text().splitlines() if line and json.loads(line)["env_steps"] <= up_to_env_steps]
        path.write_text("".join(line + "\n" for line in kept))


def train(cfg: OptionGAILConfig, log=print) -> Path:
    """Run Option-GAIL to `cfg.env_steps`; returns the last checkpoint folder."""
    from lerobot.envs.factory import make_env, make_env_pre_post_processors

    if cfg.env is None:
        raise OptionGAILError("No env given: pass --env.type (e.g. casil_fetch).")
    torch.manual_seed(cfg.seed)
    run = _Run(cfg)
    repo_id, root = training_dataset(cfg)
    demos = load_demos(repo_id, root, run.pre, run.obs_keys)
    if cfg.std_from_demos and run.env_steps == 0:
        before = run.policy.log_std.exp().mean().item()
        after = fit_action_std(run.policy, demos).mean().item()
        log(f"action std set from the demos: mean {before:.3f} -> {after:.3f} (normalised action units)")
    envs = make_env(cfg.env, n_envs=cfg.num_envs)
    env = next(iter(next(iter(envs.values())).values()))
    env_pre, env_post = make_env_pre_post_processors(cfg.env, run.policy.config)
    processors = (env_pre, env_post, run.pre, run.post)
    progress = Path(cfg.output_dir) / "progress.jsonl"
    Path(cfg.output_dir).mkdir(parents=True, exist_ok=True)
    _progress_lines(progress, run.env_steps)
    log(f"Option-GAIL: {len(demos)} demo episodes, {cfg.num_envs} envs of {cfg.env.type}, "
        f"{run.env_steps}/{cfg.env_steps} env steps done")
    last_saved = run.env_steps
    checkpoint = Path(cfg.output_dir) / "checkpoints" / "last"
    try:
        while run.env_steps < cfg.env_steps:
            t0 = time.perf_counter()
            batches, sampled = [], 0
            while sampled < cfg.steps_per_iteration:
                first_seed = cfg.seed + (run.iteration * 1000 + len(batches)) * cfg.num_envs
                batch = sample_episodes(env, run.policy, processors, run.obs_keys,
                                        list(range(first_seed, first_seed + cfg.num_envs)))  # fmt: skip
                batches.append(batch)
                sampled += batch.env_steps
            batch = concat_batches(batches)  # one PPO update on all of the iteration's episodes
            demo = demo_steps(run.policy, demos, run.obs_keys)
            if cfg.absorbing_end:
                demo = with_absorbing(demo, len(demos))  # every demo ends where its task is done
            accuracy = update_discriminator(run.disc, run.disc_opt, _policy_steps(batch, cfg.absorbing_end), demo,
                                            cfg.discriminator_epochs, cfg.discriminator_batch_size)  # fmt: skip
            warmup = run.iteration < cfg.critic_warmup_iterations
            run.ppo_opt.param_groups[0]["lr"] = 0.0 if warmup else cfg.policy_lr
            rewards = _rewards(run.disc, batch)
            absorbing_reward = run.disc.absorbing_reward() if cfg.absorbing_end else None
            stats = ppo_update(run.policy, run.critic, batch, rewards, cfg.ppo, run.ppo_opt, absorbing_reward)
            run.env_steps += sampled
            run.iteration += 1
            run.wall_s += time.perf_counter() - t0
            success = float(np.mean(batch.success))
            line = {"iteration": run.iteration, "env_steps": run.env_steps, "wall_s": run.wall_s,
                    "sampled_success": success, "discriminator_accuracy": accuracy,
                    "mean_reward": float(rewards.sum() / batch.valid.sum()), "absorbing_reward": absorbing_reward,
                    "terminated": float(batch.terminated.float().mean()), "critic_only": warmup, **stats}  # fmt: skip
            with progress.open("a") as f:
                f.write(json.dumps(line) + "\n")
            log(f"iteration {run.iteration}: {run.env_steps}/{cfg.env_steps} env steps, sampled success "
                f"{100 * success:.0f} %, discriminator accuracy {100 * accuracy:.0f} %, reward {line['mean_reward']:.3f}"
                f"{' (critic only)' if warmup else ''}")
            if run.env_steps - last_saved >= cfg.save_every or run.env_steps >= cfg.env_steps:
                checkpoint = run.save(cfg)
                last_saved = run.env_steps
                log(f"checkpoint {checkpoint}")
    finally:
        env.close()
    return checkpoint
