"""Weight averaging: a policy that acts with an exponential moving average of the weights it is trained with.

The optimizer's last iterate moves with every minibatch; a rollout that hinges on a precise contact can pass or
fail on that noise, so checkpoints a few thousand steps apart score far apart. The average of the recent
iterates is a steadier point of the same training run (Polyak averaging; Diffusion Policy evaluates it too).

    trained weights  theta_t        (the optimizer's; training's forward pass and the loss use them)
    averaged weights  avg_t = d_t * avg_(t-1) + (1 - d_t) * theta_t,   d_t = min(decay, t / (10 + t)),  t = 0, 1, ...

The first update copies the weights (d_0 = 0) and the warm-up of d_t keeps the early average from holding on to
the weights of the first, fast-changing steps. Until the first update there is no average, and the policy acts
with its trained weights (a checkpoint trained without averaging, loaded with `ema_decay` > 0).
LeRobot's trainer calls `policy.update()` after every optimizer step (`lerobot_train.update_policy`); the mixin's
`update` advances the average there. A policy in eval mode (which `from_pretrained` leaves it in and
`select_action` switches to) acts with the averaged weights; `train()` puts the trained ones back. Both sets are
saved in `model.safetensors` in that fixed layout (the trained weights under the parameters' names, the average
under `weight_average.*`), whatever the mode when saving, so `lerobot-train --resume` continues the same run, and
a checkpoint loaded with `--policy.ema_decay=0` acts with its trained weights.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


# Checkpoints written before `ema_decay` existed were trained without an average: they load with it off (their
# config.json lacks the field), so they neither average on `--resume` nor report the average's keys as missing.
WITHOUT_AVERAGE = {"ema_decay": 0.0}


AVERAGE_PREFIX = "weight_average."  # the average's keys in a saved state dict


def _buffer_name(parameter_name: str) -> str:
    return parameter_name.replace(".", "__")  # buffer names cannot hold dots


class WeightAverage(nn.Module):
    """Buffers holding the exponential moving average of every parameter of a module, and the update count."""

    def __init__(self, module: nn.Module, decay: float):
        super().__init__()
        if not 0.0 < decay < 1.0:
            raise ValueError(f"The weight average's decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))
        for name, p in module.named_parameters():
            self.register_buffer(_buffer_name(name), p.detach().clone())

    def _pairs(self, module: nn.Module) -> tuple[list[Tensor], list[Tensor]]:
        """(parameters, their averages) in the same order. A parameter whose shape changed since the average was
        made (an embedding grown for new tasks) gets an average of the new shape: the old average where the two
        overlap, the parameter's own values elsewhere."""
        params, shadows = [], []
        for name, p in list(module.named_parameters()):  # (a list: buffers may be registered on the way)
            key = _buffer_name(name)
            shadow = getattr(self, key, None)
            if shadow is None or shadow.shape != p.shape:
                grown = p.detach().clone()
                if shadow is not None and shadow.dim() == p.dim():
                    overlap = tuple(slice(0, min(a, b)) for a, b in zip(shadow.shape, p.shape, strict=True))
                    grown[overlap] = shadow[overlap].to(grown)
                self.register_buffer(key, grown)
                shadow = grown
            params.append(p.data)
            shadows.append(shadow)
        return params, shadows

    @torch.no_grad()
    def update(self, module: nn.Module) -> None:
        """Move the average towards `module`'s current parameters (after an optimizer step)."""
        n = int(self.updates)
        decay = min(self.decay, n / (10.0 + n))
        params, shadows = self._pairs(module)
        torch._foreach_lerp_(shadows, params, 1.0 - decay)
        self.updates += 1

    @torch.no_grad()
    def swap(self, module: nn.Module) -> None:
        """Exchange `module`'s parameters with their averages, in place (so parameter objects, the optimizer's
        references and the tensors' version counters all stay valid)."""
        params, shadows = self._pairs(module)
        for p, s in zip(params, shadows, strict=True):
            held = p.clone()
            p.copy_(s)
            s.copy_(held)


class WeightAveragingMixin:
    """For `PreTrainedPolicy` subclasses whose config has `ema_decay`: call `_init_weight_average()` at the end
    of `__init__` (after every parameter exists). With `ema_decay` 0 it does nothing."""

    _acting_with_average = False

    def _init_weight_average(self) -> None:
        decay = self.config.ema_decay
        self.weight_average = WeightAverage(self, decay) if decay > 0 else None
        self._acting_with_average = False

    def adopt_acting_weights(self) -> None:
        """Make the weights the policy acts with (the average, where there is one) its trained weights, and stop
        averaging (`ema_decay` 0): for training that goes on from a checkpoint outside LeRobot's trainer, e.g.
        Option-GAIL's online updates, which must start from, and save, the weights the checkpoint acts with.
        Leaves the policy in eval mode; with no average left, the mode no longer swaps weights."""
        if self.weight_average is not None:
            self.train(False)  # the average in, where it has been updated
            self.weight_average = None
            self._acting_with_average = False
            self.config.ema_decay = 0.0

    def update(self) -> None:
        """Called by LeRobot's trainer after each optimizer step."""
        if self.weight_average is not None:
            if self._acting_with_average:
                raise RuntimeError("update() was called in eval mode, where the policy holds its averaged "
                                   "weights; call policy.train() before the optimizer step.")
            self.weight_average.update(self)

    def train(self, mode: bool = True):
        super().train(mode)
        average = getattr(self, "weight_average", None)
        if average is None:
            return self
        # The mode decides which weights are in. (`updates` is read only on the way to eval mode: LeRobot's
        # trainer calls train() at every step, and reading a GPU tensor would synchronise it.)
        act_with_average = not mode and int(average.updates) > 0
        if act_with_average != self._acting_with_average:
            average.swap(self)
            self._acting_with_average = act_with_average
        return self

    def state_dict(self, *, destination=None, prefix: str = "", keep_vars: bool = False):
        # The saved layout whatever the mode: in eval mode the parameters hold the average and the buffers the
        # trained weights, so each pair's entries trade places (no copy: the tensors are the live ones).
        state = super().state_dict(destination=destination, prefix=prefix, keep_vars=keep_vars)
        if self._acting_with_average:
            for name, _ in self.named_parameters():
                key, average_key = prefix + name, f"{prefix}{AVERAGE_PREFIX}{_buffer_name(name)}"
                state[key], state[average_key] = state[average_key], state[key]
        return state

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        # The state dict's layout is the saved one (trained weights under the parameters' names): load it into
        # that layout, then let the mode pick the weights again.
        if self.weight_average is None:
            # Loaded with `ema_decay` 0 (to act with the trained weights): the saved average is not wanted, and
            # is not a mismatch to report key by key.
            state_dict = {k: v for k, v in state_dict.items() if not k.startswith(AVERAGE_PREFIX)}
        if self._acting_with_average:
            self.weight_average.swap(self)
            self._acting_with_average = False
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self.train(self.training)
        return result
