"""The option-aware discriminator D(s, a, c_prev, c) and the imitation reward it gives."""

import torch
from torch import Tensor, nn


class OptionDiscriminator(nn.Module):
    """Logit that a step (s, a, c_prev, c) came from the policy rather than from a demo.

    Options enter one-hot: the previous option has K + 1 values (K is H-BC's "start", before the first step),
    the current one K. With the options in its input, D can tell a policy whose steps look like the demos' but
    switch skills where the demos never do, which is what makes the imitation option-aware.

    With `absorbing` the input has one more flag, set on the *absorbing state* an episode enters when the env
    terminates it (its task done) and zero elsewhere; an absorbing row has every other input zero. Demos end in
    it, so D learns how demo-like ending is, and ending gets a learned reward instead of none (see
    `lerobot_casil.option_gail.ppo.end_values`).
    """

    def __init__(self, obs_dim: int, action_dim: int, num_options: int, hidden: int = 256, absorbing: bool = False):
        super().__init__()
        self.obs_dim, self.action_dim, self.num_options, self.absorbing = obs_dim, action_dim, num_options, absorbing
        in_dim = obs_dim + action_dim + (num_options + 1) + num_options + int(absorbing)
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                                 nn.Linear(hidden, 1))  # fmt: skip

    def forward(self, obs: Tensor, action: Tensor, prev_option: Tensor, option: Tensor,
                absorbing: Tensor | None = None) -> Tensor:  # fmt: skip
        """(N, obs_dim), (N, A), (N,) in 0..K, (N,) in 0..K-1, optional (N,) bool -> (N,) logits (policy: high,
        demo: low)."""
        k = self.num_options
        parts = [obs, action, nn.functional.one_hot(prev_option, k + 1).to(obs), nn.functional.one_hot(option, k).to(obs)]
        if self.absorbing:
            flag = torch.zeros_like(obs[:, 0]) if absorbing is None else absorbing.to(obs)
            keep = 1.0 - flag[:, None]  # an absorbing row is the flag alone
            parts = [p * keep for p in parts] + [flag[:, None]]
        return self.net(torch.cat(parts, dim=-1)).squeeze(-1)

    def reward(self, obs: Tensor, action: Tensor, prev_option: Tensor, option: Tensor,
               absorbing: Tensor | None = None) -> Tensor:  # fmt: skip
        """-log sigmoid(D): near 0 for steps D is sure the policy made, large for steps it takes for a demo's."""
        return -nn.functional.logsigmoid(self(obs, action, prev_option, option, absorbing))

    def absorbing_reward(self) -> float:
        """The reward of one step in the absorbing state."""
        with torch.no_grad():
            return float(self.reward(*absorbing_rows(1, self.obs_dim, self.action_dim, self.net[0].weight.device)))

    def loss(self, policy_steps: tuple[Tensor, ...], demo_steps: tuple[Tensor, ...]) -> tuple[Tensor, float]:
        """Binary cross-entropy, policy steps labelled 1 and demo steps 0; and the accuracy on both."""
        p, e = self(*policy_steps), self(*demo_steps)
        logits = torch.cat([p, e])
        labels = torch.cat([torch.ones_like(p), torch.zeros_like(e)])
        accuracy = ((logits > 0).float() == labels).float().mean().item()
        return nn.functional.binary_cross_entropy_with_logits(logits, labels), accuracy


def absorbing_rows(count: int, obs_dim: int, action_dim: int, device=None) -> tuple[Tensor, ...]:
    """`count` absorbing-state steps (obs, action, prev_option, option, absorbing): zeros and the flag."""
    zeros = torch.zeros(count, dtype=torch.long, device=device)
    return (torch.zeros(count, obs_dim, device=device), torch.zeros(count, action_dim, device=device), zeros, zeros,
            torch.ones(count, dtype=torch.bool, device=device))  # fmt: skip


def with_absorbing(steps: tuple[Tensor, ...], ends: int) -> tuple[Tensor, ...]:
    """Steps (obs, action, prev_option, option) with their absorbing flag (False) and `ends` absorbing rows after."""
    obs, action = steps[0], steps[1]
    flags = torch.zeros(obs.shape[0], dtype=torch.bool, device=obs.device)
    extra = absorbing_rows(ends, obs.shape[1], action.shape[1], obs.device)
    return tuple(torch.cat([x, y]) for x, y in zip((*steps, flags), extra, strict=True))
