"""The option-aware discriminator D(s, a, c_prev, c) and the imitation reward it gives."""

import torch
from torch import Tensor, nn


class OptionDiscriminator(nn.Module):
    """Logit that a step (s, a, c_prev, c) came from the policy rather than from a demo.

    Options enter one-hot: the previous option has K + 1 values (K is H-BC's "start", before the first step),
    the current one K. With the options in its input, D can tell a policy whose steps look like the demos' but
    switch skills where the demos never do, which is what makes the imitation option-aware.
    """

    def __init__(self, obs_dim: int, action_dim: int, num_options: int, hidden: int = 256):
        super().__init__()
        self.num_options = num_options
        in_dim = obs_dim + action_dim + (num_options + 1) + num_options
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
                                 nn.Linear(hidden, 1))  # fmt: skip

    def forward(self, obs: Tensor, action: Tensor, prev_option: Tensor, option: Tensor) -> Tensor:
        """(N, obs_dim), (N, A), (N,) in 0..K, (N,) in 0..K-1 -> (N,) logits (policy: high, demo: low)."""
        k = self.num_options
        x = torch.cat([obs, action, nn.functional.one_hot(prev_option, k + 1).to(obs),
                       nn.functional.one_hot(option, k).to(obs)], dim=-1)  # fmt: skip
        return self.net(x).squeeze(-1)

    def reward(self, obs: Tensor, action: Tensor, prev_option: Tensor, option: Tensor) -> Tensor:
        """-log sigmoid(D): near 0 for steps D is sure the policy made, large for steps it takes for a demo's."""
        return -nn.functional.logsigmoid(self(obs, action, prev_option, option))

    def loss(self, policy_steps: tuple[Tensor, ...], demo_steps: tuple[Tensor, ...]) -> tuple[Tensor, float]:
        """Binary cross-entropy, policy steps labelled 1 and demo steps 0; and the accuracy on both."""
        p, e = self(*policy_steps), self(*demo_steps)
        logits = torch.cat([p, e])
        labels = torch.cat([torch.ones_like(p), torch.zeros_like(e)])
        accuracy = ((logits > 0).float() == labels).float().mean().item()
        return nn.functional.binary_cross_entropy_with_logits(logits, labels), accuracy
