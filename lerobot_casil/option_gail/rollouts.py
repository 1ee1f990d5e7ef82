"""Sampling the hierarchical policy in a LeRobot vector env, the way `lerobot-eval` feeds a policy.

Each call runs one batch of episodes (one per sub-env) until every episode has ended, as `lerobot-eval` does
(LeRobot's envs freeze a sub-env after its episode ends); the steps after an episode's end are marked
invalid. Observations go through `preprocess_observation`, the env's and the policy's preprocessors;
sampled actions through the policy's and the env's postprocessors. What is stored for training is what the
policy saw (normalised observations) and did (normalised actions, options and their log-probabilities).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from lerobot_casil.option_gail.hierarchy import action_distribution, option_distribution, step_tokens
from lerobot_casil.option_gail.options import flat_obs


@dataclass
class RolloutBatch:
    """T steps x N envs (one episode each). `obs` (T, N, D) flat vector observations; `policy_obs` the
    preprocessed observation dict per step (for re-encoding in the PPO update); `valid` (T, N) False after an
    episode's end; `terminated` (N,) whether the env ended the episode (its task done) rather than its time
    limit; `final_obs` (N, D) the observation after each episode's last step (where a cut episode would go on).
    Without the last two, every end counts as a time limit with nothing after it."""

    obs: Tensor
    policy_obs: list[dict[str, Tensor]]
    tasks: list[str]
    action: Tensor  # (T, N, A) normalised
    prev_option: Tensor  # (T, N) in 0..K
    option: Tensor  # (T, N)
    logp_option: Tensor  # (T, N)
    logp_action: Tensor  # (T, N)
    valid: Tensor  # (T, N) bool
    success: np.ndarray  # (N,) the env's own success flag (reported, never a reward)
    terminated: Tensor | None = None  # (N,) bool
    final_obs: Tensor | None = None  # (N, D)

    @property
    def env_steps(self) -> int:
        return int(self.valid.sum())


def _task_strings(env, n: int) -> list[str]:
    for attr in ("task_description", "task"):
        try:
            return list(env.call(attr))
        except (AttributeError, NotImplementedError):
            continue
    return [""] * n


def _successes(info: dict, n: int) -> np.ndarray:
    final = info.get("final_info")
    source = final if isinstance(final, dict) else info
    flag = source.get("is_success") if isinstance(source, dict) else None
    return np.zeros(n, dtype=bool) if flag is None else np.asarray(flag, dtype=bool).reshape(n)


@torch.no_grad()
def sample_episodes(env, policy, processors, obs_keys: list[str], seeds: list[int]) -> RolloutBatch:
    """One episode per sub-env of `env` (seeded with `seeds`), options and actions sampled from the policy.
    `processors`: (env_preprocessor, env_postprocessor, preprocessor, postprocessor)."""
    from lerobot.envs.utils import NEW_ROLLOUT_OPTION, preprocess_observation
    from lerobot.utils.constants import ACTION

    env_pre, env_post, pre, post = processors
    n = env.num_envs
    k = policy.config.num_options
    # The option thaws LeRobot's frozen-after-the-end sub-envs; without it every batch after the first would
    # replay the first batch's terminal steps.
    observation, _ = env.reset(seed=seeds, options={NEW_ROLLOUT_OPTION: True})
    tasks = _task_strings(env, n)
    prev = torch.full((n,), k, dtype=torch.long)
    done = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    terminated_at_end = np.zeros(n, dtype=bool)
    just_ended = np.zeros(n, dtype=bool)  # their observation now is the one after their last step
    final_obs = None
    steps: dict[str, list] = {key: [] for key in ("obs", "policy_obs", "action", "prev", "option", "lp_o", "lp_a",
                                                  "valid")}  # fmt: skip
    max_steps = env.call("_max_episode_steps")[0]
    for _ in range(max_steps):
        if done.all():
            break
        batch = pre(env_pre({**preprocess_observation(observation), "task": tasks}))
        obs = {key: batch[key] for key in obs_keys}
        final_obs = _keep_final(final_obs, flat_obs(obs, obs_keys), just_ended)
        tokens = step_tokens(policy, obs, tasks)
        options = option_distribution(policy, tokens, prev)
        option = options.sample()
        actions = action_distribution(policy, tokens, option)
        action = actions.sample()
        env_action = env_post({ACTION: post(action)})[ACTION]
        observation, _, terminated, truncated, info = env.step(env_action.cpu().numpy())
        steps["obs"].append(flat_obs(obs, obs_keys))
        steps["policy_obs"].append(obs)
        steps["action"].append(action)
        steps["prev"].append(prev)
        steps["option"].append(option)
        steps["lp_o"].append(options.log_prob(option))
        steps["lp_a"].append(actions.log_prob(action).sum(-1))
        steps["valid"].append(torch.from_numpy(~done))
        ended = (terminated | truncated) & ~done
        success |= _successes(info, n) & ended
        terminated_at_end |= np.asarray(terminated, dtype=bool) & ended
        done |= ended
        just_ended = ended
        prev = option
    last = just_ended | ~done  # an episode still running at the step cap is cut here, as by a time limit
    if last.any():
        batch = pre(env_pre({**preprocess_observation(observation), "task": tasks}))
        final_obs = _keep_final(final_obs, flat_obs({key: batch[key] for key in obs_keys}, obs_keys), last)
    stack = {key: torch.stack(v) for key, v in steps.items() if key != "policy_obs"}
    return RolloutBatch(stack["obs"], steps["policy_obs"], tasks, stack["action"], stack["prev"], stack["option"],
                        stack["lp_o"], stack["lp_a"], stack["valid"], success, torch.from_numpy(terminated_at_end),
                        final_obs)  # fmt: skip


def _keep_final(final_obs: Tensor | None, obs: Tensor, just_ended: np.ndarray) -> Tensor:
    """`final_obs` with the rows of the envs that just ended taken from `obs` (the first call: a copy of `obs`,
    overwritten as the episodes end)."""
    if final_obs is None:
        return obs.clone()
    mask = torch.from_numpy(just_ended)
    final_obs[mask] = obs[mask]
    return final_obs


def concat_batches(batches: list[RolloutBatch]) -> RolloutBatch:
    """Batches of episodes side by side (N = the sum of their envs), padded to the longest with invalid steps."""
    t_len = max(b.valid.shape[0] for b in batches)

    def pad(x: Tensor, b: RolloutBatch) -> Tensor:
        extra = t_len - x.shape[0]
        return x if extra == 0 else torch.cat([x, x[-1:].expand(extra, *x.shape[1:])])

    def cat(name: str) -> Tensor:
        return torch.cat([pad(getattr(b, name), b) for b in batches], dim=1)

    valid = torch.cat([torch.cat([b.valid, b.valid.new_zeros(t_len - b.valid.shape[0], b.valid.shape[1])])
                       for b in batches], dim=1)  # fmt: skip
    policy_obs = [{key: torch.cat([b.policy_obs[min(t, len(b.policy_obs) - 1)][key] for b in batches])
                   for key in batches[0].policy_obs[0]} for t in range(t_len)]  # fmt: skip
    known = all(b.terminated is not None and b.final_obs is not None for b in batches)
    return RolloutBatch(cat("obs"), policy_obs, [t for b in batches for t in b.tasks], cat("action"),
                        cat("prev_option"), cat("option"), cat("logp_option"), cat("logp_action"), valid,
                        np.concatenate([b.success for b in batches]),
                        torch.cat([b.terminated for b in batches]) if known else None,
                        torch.cat([b.final_obs for b in batches]) if known else None)  # fmt: skip
