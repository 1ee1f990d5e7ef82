"""Hierarchical PPO on the discriminator's reward: the option level and the action level, one critic V(s, c).

    V(s, c)                          critic: one value per option (an MLP on the flat observation)
    option level   value  V_hi(s, c_prev) = sum_c p(c | s, c_prev) V(s, c);  ratio of p(c_t | s_t, c_prev)
    action level   value  V(s, c_t);                                         ratio of pi(a_t | s_t, c_t)

Each level gets its own generalised advantage estimate (GAE) of the same reward against its own value, and
the clipped PPO objective; the option level also gets an entropy bonus, so options keep being explored.

What comes after an episode's last step (`end_values`): an episode the env *terminated* (its task done) goes on
in the absorbing state, worth its discriminator reward at every step, r_abs / (1 - gamma); an episode cut by
the time limit would have gone on from its final observation, worth the critic's V(s', c). Counting nothing
after every end, as for an env whose episodes only end by failing, makes the imitation reward (always
positive) a bonus for staying in the episode, so on an env that ends an episode when its task is done the
policy learns to avoid finishing (Kostrikov et al., 2019, "Discriminator-Actor-Critic", on absorbing states).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lerobot_casil.option_gail.hierarchy import action_distribution, option_distribution, step_tokens
from lerobot_casil.option_gail.rollouts import RolloutBatch


class OptionCritic(nn.Module):
    """V(s, c) for every option c: (N, obs_dim) -> (N, K)."""

    def __init__(self, obs_dim: int, num_options: int, hidden: int = 256):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                                 nn.Linear(hidden, num_options))  # fmt: skip

    def forward(self, obs: Tensor) -> Tensor:
        return self.net(obs)


def gae(rewards: Tensor, values: Tensor, valid: Tensor, gamma: float, lam: float,
        end_value: Tensor | None = None) -> tuple[Tensor, Tensor]:  # fmt: skip
    """Advantages and returns (T, N) of per-env episodes that end at their last valid step, followed by a state
    worth `end_value` (N,) (None: 0, nothing after the end)."""
    adv = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    next_value = torch.zeros_like(rewards[0])
    after = torch.zeros_like(rewards[0]) if end_value is None else end_value.to(rewards)
    t_len = rewards.shape[0]
    for t in reversed(range(t_len)):
        mask = valid[t].to(rewards.dtype)
        last = valid[t] & (~valid[t + 1] if t + 1 < t_len else torch.ones_like(valid[t]))
        next_value = torch.where(last, after, next_value)
        delta = rewards[t] + gamma * next_value - values[t]
        running = (delta + gamma * lam * running) * mask
        adv[t] = running
        next_value = values[t] * mask
    return adv, (adv + values) * valid


@dataclass
class PPOSettings:
    """Hierarchical PPO settings (the Option-GAIL paper's, scaled to a CPU: see the trainer's config)."""

    epochs: int = 10
    minibatch_size: int = 64
    clip: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    option_entropy: float = 1e-2
    value_weight: float = 0.5
    max_grad_norm: float = 10.0
    # Stop stepping the policy once a minibatch's approximate KL divergence from the sampling policy (options
    # and actions together) exceeds 1.5 x this, before stepping on it (the critic trains on through every
    # epoch); 0: no limit. A policy that starts trained, with a narrow action std, is otherwise moved far in
    # one update by the clipped objective alone.
    target_kl: float = 0.02


def end_values(critic: OptionCritic, batch: RolloutBatch, absorbing_reward: float | None,
               gamma: float) -> Tensor | None:  # fmt: skip
    """(N,) value of what follows each episode's last step (module docstring): r_abs / (1 - gamma) where the env
    terminated it, V(final observation, last option) where it was cut. None without `absorbing_reward` or
    without the batch's ends (then nothing follows an end)."""
    if absorbing_reward is None or batch.terminated is None or batch.final_obs is None:
        return None
    last_step = batch.valid.sum(0).clamp(min=1) - 1  # valid is a prefix of each column
    last_option = batch.option.gather(0, last_step[None])[0]
    with torch.no_grad():
        cut = critic(batch.final_obs).gather(-1, last_option[:, None])[:, 0]
    return torch.where(batch.terminated, torch.full_like(cut, absorbing_reward / (1.0 - gamma)), cut)


def _clipped(logp: Tensor, old_logp: Tensor, adv: Tensor, clip: float) -> Tensor:
    ratio = (logp - old_logp).clamp(max=15.0).exp()
    return -torch.min(adv * ratio, adv * ratio.clamp(1.0 - clip, 1.0 + clip)).mean()


def _normalised(x: Tensor) -> Tensor:
    return (x - x.mean()) / (x.std() + 1e-8) if x.numel() > 1 else x * 0.0


def ppo_update(policy, critic: OptionCritic, batch: RolloutBatch, rewards: Tensor, settings: PPOSettings,
               optimizer: torch.optim.Optimizer, absorbing_reward: float | None = None) -> dict:  # fmt: skip
    """Several epochs of minibatch PPO on one rollout batch (rewards (T, N) from the discriminator); the optimizer
    holds the policy's and the critic's parameters. `absorbing_reward`: the discriminator's reward of the
    absorbing state (None: nothing follows an episode's end). Returns the last epoch's mean losses, the number
    of minibatch steps taken, how many of them stepped the policy, and whether `settings.target_kl` stopped it."""
    with torch.no_grad():
        t_len, n = batch.valid.shape
        flat = batch.obs.reshape(t_len * n, -1)
        values = critic(flat).reshape(t_len, n, -1)  # (T, N, K)
        tokens = torch.cat([step_tokens(policy, obs, batch.tasks) for obs in batch.policy_obs])
        p_next = option_distribution(policy, tokens, batch.prev_option.reshape(-1)).probs.reshape(t_len, n, -1)
        v_hi = (values * p_next).sum(-1)
        v_lo = values.gather(-1, batch.option[..., None])[..., 0]
        # One value after the end for both levels: the option is taken to go on past a time limit.
        after = end_values(critic, batch, absorbing_reward, settings.gamma)
        adv_hi, ret_hi = gae(rewards, v_hi, batch.valid, settings.gamma, settings.lam, after)
        adv_lo, ret_lo = gae(rewards, v_lo, batch.valid, settings.gamma, settings.lam, after)

    idx = batch.valid.reshape(-1).nonzero().squeeze(1)  # only the steps inside an episode
    obs_keys = list(batch.policy_obs[0])
    policy_obs = {key: torch.cat([o[key] for o in batch.policy_obs]) for key in obs_keys}  # (T*N, ...)
    tasks = batch.tasks * t_len
    fields = dict(obs=flat, prev=batch.prev_option.reshape(-1), option=batch.option.reshape(-1),
                  action=batch.action.reshape(t_len * n, -1), lp_o=batch.logp_option.reshape(-1),
                  lp_a=batch.logp_action.reshape(-1), adv_hi=adv_hi.reshape(-1), adv_lo=adv_lo.reshape(-1),
                  ret_hi=ret_hi.reshape(-1), ret_lo=ret_lo.reshape(-1), p_next=p_next.reshape(t_len * n, -1))  # fmt: skip
    stats, steps, policy_steps, stopped = {}, 0, 0, False
    for _ in range(settings.epochs):
        totals = {"option_loss": 0.0, "action_loss": 0.0, "value_loss": 0.0, "option_entropy": 0.0}
        order = idx[torch.randperm(idx.numel())]
        chunks = order.split(settings.minibatch_size)
        epoch_steps, counts = 0, {}
        for mb in chunks:
            f = {key: v[mb] for key, v in fields.items()}
            v = critic(f["obs"])
            value_loss = ((v.gather(-1, f["option"][:, None])[:, 0] - f["ret_lo"]) ** 2).mean() + (
                ((v * f["p_next"]).sum(-1) - f["ret_hi"]) ** 2).mean()
            loss = settings.value_weight * value_loss
            parts = {"value_loss": value_loss}
            if not stopped:
                tokens = step_tokens(policy, {key: x[mb] for key, x in policy_obs.items()}, [tasks[i] for i in mb])
                options = option_distribution(policy, tokens, f["prev"])
                actions = action_distribution(policy, tokens, f["option"])
                logp_o, logp_a = options.log_prob(f["option"]), actions.log_prob(f["action"]).sum(-1)
                if settings.target_kl > 0:
                    with torch.no_grad():
                        log_ratio = logp_o + logp_a - f["lp_o"] - f["lp_a"]
                        stopped = float((log_ratio.exp() - 1 - log_ratio).mean()) > 1.5 * settings.target_kl
                if not stopped:  # from here on the policy stays put and the critic goes on fitting the returns
                    parts.update(option_loss=_clipped(logp_o, f["lp_o"], _normalised(f["adv_hi"]), settings.clip),
                                 action_loss=_clipped(logp_a, f["lp_a"], _normalised(f["adv_lo"]), settings.clip),
                                 option_entropy=options.entropy().mean())  # fmt: skip
                    loss = loss + parts["option_loss"] + parts["action_loss"] - settings.option_entropy * parts["option_entropy"]
                    policy_steps += 1
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_([p for g in optimizer.param_groups for p in g["params"]], settings.max_grad_norm)
            optimizer.step()  # parameters without a gradient (the policy's, once stopped) are left as they are
            for key, value in parts.items():
                totals[key] += float(value.detach())
            for key in parts:
                counts[key] = counts.get(key, 0) + 1
            epoch_steps += 1
        # each loss's mean over the minibatches of the last epoch that computed it
        stats.update({key: totals[key] / counts[key] for key in counts if counts[key]})
        steps += epoch_steps
    return {**stats, "ppo_steps": steps, "policy_steps": policy_steps, "stopped_by_kl": stopped}
