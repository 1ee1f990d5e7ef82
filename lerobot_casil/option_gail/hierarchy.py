"""H-BC's two levels as the distributions on-policy training needs: p(c | s, c_prev) and pi(a | s, c).

`HBCPolicy.select_action` is greedy (most likely option, mean action), which is what evaluation runs;
Option-GAIL samples from both levels and scores the samples' log-probabilities, here. Observations are the
policy preprocessor's output (normalised), actions normalised too.
"""

import torch
from torch import Tensor
from torch.distributions import Categorical, Normal

from lerobot_casil.policies.hbc.modeling_hbc import HBCPolicy


def step_tokens(policy: HBCPolicy, obs: dict[str, Tensor], tasks: list[str]) -> Tensor:
    """(N, d) tokens of N single steps (observation keys (N, ...)), each with its task's goal token."""
    n = len(tasks)
    return policy._encode(obs, (n,), policy.goal({"task": tasks}, n, policy.log_std.device))


def option_distribution(policy: HBCPolicy, tokens: Tensor, prev_option: Tensor) -> Categorical:
    """p(c | s, c_prev) for each step: (N,) over K options; `prev_option` in 0..K (K: the episode start)."""
    log_trans = policy._transition_logp(tokens)  # (N, K+1, K)
    return Categorical(logits=log_trans[torch.arange(tokens.shape[0], device=tokens.device), prev_option])


def action_distribution(policy: HBCPolicy, tokens: Tensor, option: Tensor) -> Normal:
    """pi(a | s, c) for each step: a diagonal Gaussian (N, A) in normalised action units."""
    means = policy._action_means(tokens)  # (N, K, A)
    mean = means[torch.arange(tokens.shape[0], device=tokens.device), option]
    log_std = policy.log_std.clamp(policy.config.min_log_std, policy.config.max_log_std)[option]
    return Normal(mean, log_std.exp())
