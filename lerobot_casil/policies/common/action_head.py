"""The action head shared by CasIL's low level and BC: a regression of the action, or a Gaussian mixture over it.

The paper's policy loss is -log pi(a | skill, goal, observations). A squared error ("mse") is that loss for a
Gaussian of fixed width, whose best prediction is the demos' mean action in a state; "l1" is it for a Laplace
distribution, whose best prediction is the median. Where demos do two different things from about the same
state (a skill's sub-steps switch on a threshold, or on a count of steps the window cannot see), the mean is
neither, and a closed loop that follows it can slow to a stall between them. "gmm" keeps K Gaussian components
per step (each with its own mean and per-dimension width, and a weight that depends on the input), trains them
by their log-likelihood, and acts by the mean of the component most likely in that state, so it follows one
of the things the demos did, deterministically (a reloaded policy gives identical actions).

    hidden (..., d) --Linear--> [K weights | K x A means | K x A widths]      (gmm)
                    --Linear--> A actions                                       (mse, l1)
"""

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

ACTION_LOSSES = ("mse", "l1", "gmm")
MIN_STD = 0.01  # in normalised action units: a component never claims more precision than this


class ActionHead(nn.Linear):
    """A linear layer whose output is read as actions (`loss` "mse"/"l1") or as a K-component Gaussian mixture
    over them ("gmm"). A subclass of `nn.Linear`, so a checkpoint's `action_head.weight` / `.bias` keep their
    names whatever the loss."""

    def __init__(self, dim: int, action_dim: int, loss: str = "mse", mixtures: int = 5):
        if loss not in ACTION_LOSSES:
            raise ValueError(f"action loss must be one of {ACTION_LOSSES}, got {loss!r}")
        self.kind, self.action_dim = loss, action_dim
        self.mixtures = mixtures if loss == "gmm" else 1
        super().__init__(dim, action_dim if loss != "gmm" else mixtures * (1 + 2 * action_dim))

    def _mixture(self, raw: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """raw (..., K (1 + 2A)) -> log weights (..., K), means (..., K, A), widths (..., K, A)."""
        k, a = self.mixtures, self.action_dim
        logits, means, widths = raw.split([k, k * a, k * a], dim=-1)
        means = means.unflatten(-1, (k, a))
        std = F.softplus(widths.unflatten(-1, (k, a))) + MIN_STD
        return logits.log_softmax(-1), means, std

    def actions(self, raw: Tensor) -> Tensor:
        """The action to take, (..., A): the regression itself, or the mean of the most likely component."""
        if self.kind != "gmm":
            return raw
        log_w, means, _ = self._mixture(raw)
        best = log_w.argmax(-1, keepdim=True)[..., None].expand(*means.shape[:-2], 1, self.action_dim)
        return means.gather(-2, best).squeeze(-2)

    def loss(self, raw: Tensor, target: Tensor, valid: Tensor) -> Tensor:
        """Mean loss per action dimension over the valid steps only. raw (B, W, out), target (B, W, A),
        valid (B, W) bool."""
        mask = valid.to(raw.dtype)
        if self.kind == "gmm":
            log_w, means, std = self._mixture(raw)
            z = (target[..., None, :] - means) / std
            log_n = (-0.5 * z**2 - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)  # (B, W, K)
            per_step = -torch.logsumexp(log_w + log_n, dim=-1) / self.action_dim
            return (per_step * mask).sum() / mask.sum().clamp(min=1.0)
        err = (raw - target).abs() if self.kind == "l1" else (raw - target) ** 2
        return (err * mask[..., None]).sum() / (mask.sum() * err.shape[-1]).clamp(min=1.0)
