"""Pieces for policies that read a short window of recent steps: a causal transformer, a rolling history and the
window's validity mask. Shared by CasIL's skill policy and the flat BC baseline (their action head and its masked
loss: `action_head.py`)."""

import torch
from torch import Tensor, nn


class CausalStepTransformer(nn.Module):
    """Decision-Transformer-style causal encoder over [conditioning token, step_1, ..., step_W].

    The conditioning token (an option, a task) sits first and is visible to every step, so no attention row is
    ever fully masked even when the early steps are padding. Returns one hidden vector per step.
    """

    def __init__(self, dim: int, n_heads: int, n_layers: int, dim_feedforward: int, dropout: float,
                 window: int, max_steps: int):
        super().__init__()
        self.max_steps = max_steps
        self.pos = nn.Embedding(max_steps, dim)
        layer = nn.TransformerEncoderLayer(dim, n_heads, dim_feedforward, dropout, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        w = window + 1
        self.register_buffer("causal_mask", torch.triu(torch.ones(w, w, dtype=torch.bool), 1), persistent=False)

    def forward(self, first: Tensor, tokens: Tensor, valid: Tensor, steps: Tensor) -> Tensor:
        """first (B, d), tokens (B, W, d), valid (B, W) bool, steps (B, W) long position ids -> (B, W, d)."""
        x = torch.cat([first[:, None], tokens + self.pos(steps.clamp(0, self.max_steps - 1))], dim=1)
        pad = torch.cat([torch.zeros_like(valid[:, :1]), ~valid], dim=1)
        return self.norm(self.encoder(x, mask=self.causal_mask, src_key_padding_mask=pad)[:, 1:])


def push_history(history: Tensor, history_len: Tensor, token: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Append one step to a right-aligned rolling window.

    history (B, W, d), history_len (B,) valid entries at its right end, token (B, d).
    Returns the new history, the new lengths and the (B, W) validity mask of its slots.
    """
    w = history.shape[1]
    history = torch.cat([history[:, 1:], token[:, None]], dim=1)
    history_len = (history_len + 1).clamp(max=w)
    slots = torch.arange(w, device=history.device)
    valid = slots[None] >= (w - history_len)[:, None]
    return history, history_len, valid


def window_validity(batch: dict[str, Tensor], b: int, w: int, device) -> Tensor:
    """(B, W) bool: the window slots that are real frames of the sample's episode, not LeRobot's padding.

    LeRobot pads a window that reaches before the episode start by repeating the first frame and marks those
    slots in `<key>_is_pad`; every such mask is honoured.
    """
    valid = torch.ones(b, w, dtype=torch.bool, device=device)
    for key, value in batch.items():
        if key.endswith("_is_pad"):
            valid = valid & ~value.bool().reshape(b, w)
    return valid
