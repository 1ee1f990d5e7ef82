"""The EM step of Option-GAIL: the demos' options under the current policy (hard EM: the most likely sequence).

Demos carry no option labels. Each iteration, every demo episode gets the option sequence that H-BC's current
two levels find most likely (Viterbi over p(c_t | s_t, c_{t-1}) pi(a_t | s_t, c_t), starting from the start
option), so the discriminator compares the policy's options with options the same policy would give the demos,
and both move together as the policy changes.
"""

from dataclasses import dataclass

import torch
from torch import Tensor

from lerobot_casil.option_gail.hierarchy import step_tokens
from lerobot_casil.policies.hbc.modeling_hbc import HBCPolicy


def viterbi(log_trans: Tensor, log_act: Tensor) -> Tensor:
    """Most likely options (T,) of one episode from log p(c_t | s_t, c_{t-1}) (T, K+1, K) and log pi(a_t | s_t, c)
    (T, K); the previous option of the first step is the start option K."""
    t_len, k = log_act.shape
    score = log_trans[0, k] + log_act[0]  # (K,)
    back = []
    for t in range(1, t_len):
        cand = score[:, None] + log_trans[t, :k]  # (K previous, K next)
        best, arg = cand.max(0)
        back.append(arg)
        score = best + log_act[t]
    path = [int(score.argmax())]
    for arg in reversed(back):
        path.append(int(arg[path[-1]]))
    return torch.tensor(path[::-1], dtype=torch.long, device=log_act.device)


@dataclass
class DemoEpisode:
    """One demo, normalised as the policy preprocessor normalises: observation keys (T, ...) and actions (T, A)."""

    obs: dict[str, Tensor]
    action: Tensor
    task: str


@torch.no_grad()
def demo_steps(policy: HBCPolicy, demos: list[DemoEpisode], obs_keys: list[str]) -> tuple[Tensor, ...]:
    """All demo steps with their inferred options: (obs (N, D), action (N, A), prev_option (N,), option (N,))."""
    obs_rows, actions, prevs, options = [], [], [], []
    k = policy.config.num_options
    for ep in demos:
        tokens = step_tokens(policy, ep.obs, [ep.task] * ep.action.shape[0])
        log_act, _ = policy._action_logp(tokens, ep.action)
        path = viterbi(policy._transition_logp(tokens), log_act)
        prevs.append(torch.cat([path.new_tensor([k]), path[:-1]]))
        options.append(path)
        obs_rows.append(flat_obs(ep.obs, obs_keys))
        actions.append(ep.action)
    return torch.cat(obs_rows), torch.cat(actions), torch.cat(prevs), torch.cat(options)


@torch.no_grad()
def fit_action_std(policy: HBCPolicy, demos: list[DemoEpisode]) -> Tensor:
    """Set each option's action std to its maximum-likelihood value on the demos: the root-mean-square of the demo
    actions around the policy's means, under the demos' most likely options (per option and action dimension;
    an option no demo step uses keeps its std). Returns the new stds (K, A).

    H-BC learns its std by gradient steps from 1 and, at a checkpoint that already imitates well, the std is
    often still near the actions' whole spread; sampled with that std the policy is close to random, and the
    discriminator tells its steps from the demos' by the noise alone."""
    k = policy.config.num_options
    sq = torch.zeros(k, policy.log_std.shape[1])
    counts = torch.zeros(k)
    for ep in demos:
        tokens = step_tokens(policy, ep.obs, [ep.task] * ep.action.shape[0])
        log_act, means = policy._action_logp(tokens, ep.action)  # (T, K), (T, K, A)
        path = viterbi(policy._transition_logp(tokens), log_act)
        residual = ep.action - means[torch.arange(path.numel()), path]
        sq.index_add_(0, path, residual.pow(2))
        counts.index_add_(0, path, torch.ones(path.numel()))
    used = counts > 0
    std = policy.log_std.exp().clone()
    std[used] = (sq[used] / counts[used, None]).sqrt().clamp(min=1e-3)
    log_std = std.log().clamp(policy.config.min_log_std, policy.config.max_log_std)
    policy.log_std.copy_(log_std)
    return log_std.exp()


def flat_obs(obs: dict[str, Tensor], keys: list[str]) -> Tensor:
    """The vector observation keys concatenated in `keys` order: what the discriminator and critic read."""
    return torch.cat([obs[key].flatten(1) for key in keys], dim=-1)
