"""The cognition generator (the paper's high level): which skill of the task's prior runs next, and for how long.

    goal text G ──GLU──► g ──► FiLM(γ, β) ──┐
    observations since the skill started ──► tokens ──► γ·x + β + step position ──────────────┐
    options executed so far ──LSTM──► query   (a learned "chain unknown" query when hidden)   │
    prior slots k = 1..K: option embedding + slot position k + place in the chain (done / n-th still
                          to do / unknown) ────────────────────────────────────────────────────┤
                                         ▼                                                 ▼
                  transformer decoder: query attends to [goal token, fused observation tokens, slot tokens]
                                         │
                                         ├──► pointer: score of each slot of *this* prior ──► slot logits (K)
                                         └──► log(1 + H): the skill's duration

The answer is a slot of the prior, not an entry of a fixed skill vocabulary, and each slot carries its
position and its place relative to the chain: done, or the n-th slot still to do in the prior's order. "Which
skill comes next" is then a property of the slot ("first still to do") that means the same in every prior, so
a prior listing known skills in an order never demonstrated is followed without retraining, while the
observations can still overrule it (a skill to repeat, one already done). The chain is the options that
actually ran (in training the demo's aligned options, at run time the policy's own choices and any skills
commanded by `set_skill`), so a detour shows up as a done slot out of order.
"""

import math

import torch
from torch import Tensor, nn

from lerobot_casil.policies.casil.configuration_casil import CasILConfig
from lerobot_casil.policies.common.encoders import GLU

NEG_INF = -1e9  # finite "minus infinity" for masked logits: keeps softmax / cross-entropy NaN-free

TO_DO, DONE, UNKNOWN = 0, 1, 2  # slot status
MAX_TO_DO_RANK = 7  # slots further than this down the to-do list share one code


def mark_run(status: Tensor, slot_options: Tensor, slot_valid: Tensor, option: Tensor, ran: Tensor) -> Tensor:
    """`status` (B, K) after `option` (B,) ran in the rows where `ran` (B,) is True: it marks the first slot still
    to do that holds it (so a skill listed twice is done twice); an option the prior does not list marks nothing."""
    match = (slot_options == option[:, None]) & slot_valid & (status == TO_DO)  # (B, K)
    first = match.float().argmax(1)  # the first matching slot (0 when none: masked out below)
    rows = (ran & match.any(1)).nonzero().squeeze(1)
    status = status.clone()
    status[rows, first[rows]] = DONE
    return status


def slot_status(slot_options: Tensor, slot_valid: Tensor, executed: Tensor, executed_len: Tensor) -> Tensor:
    """(B, K) status of each prior slot after the options `executed` (B, L) (the first `executed_len` of each
    row) ran, in order (`mark_run` for each)."""
    status = torch.full_like(slot_options, TO_DO)
    for j in range(executed.shape[1]):
        status = mark_run(status, slot_options, slot_valid, executed[:, j], j < executed_len)
    return status


def slot_positions(k: int, d: int, device) -> Tensor:
    """(K, d) sinusoidal code of slot index 0..K-1: fixed, so a prior longer than any seen in training still has
    a position for every slot."""
    position = torch.arange(k, device=device, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, d, 2, device=device, dtype=torch.float32) * (-math.log(100.0) / d))
    code = torch.zeros(k, d, device=device)
    code[:, 0::2] = torch.sin(position * freq)
    code[:, 1::2] = torch.cos(position * freq)
    return code


def chain_codes(status: Tensor, slot_valid: Tensor) -> Tensor:
    """(B, K) code of each slot's place relative to the chain: 0 unknown, 1 done, 2 + n for the n-th slot still
    to do (n = 0: the prior's next skill), n clipped at MAX_TO_DO_RANK."""
    to_do = (status == TO_DO) & slot_valid
    rank = (to_do.long().cumsum(1) - 1).clamp(0, MAX_TO_DO_RANK)
    codes = torch.where(to_do, 2 + rank, 1)
    return torch.where(status == UNKNOWN, 0, codes)


class CognitionGenerator(nn.Module):
    """F(next slot | G, observations since the last skill start, options executed so far, the prior's slots),
    plus the duration H(t) of the skill it starts."""

    def __init__(self, config: CasILConfig):
        super().__init__()
        d = config.dim_model
        self.goal_proj = GLU(config.text_feature_dim, config.text_embed_dim)
        self.goal_token = nn.Linear(config.text_embed_dim, d)
        self.film = nn.Linear(config.text_embed_dim, 2 * d)  # FiLM: per-channel scale and shift from G
        self.obs_pos = nn.Embedding(config.max_skill_steps, d)
        self.slot_chain = nn.Embedding(MAX_TO_DO_RANK + 3, d)  # chain_codes
        self.chain_start = nn.Parameter(torch.zeros(1, 1, d))  # the "no option yet" input of the LSTM
        self.chain_lstm = nn.LSTM(d, config.lstm_hidden_dim, batch_first=True)
        self.chain_out = nn.Linear(config.lstm_hidden_dim, d)
        self.chain_unknown = nn.Parameter(torch.zeros(1, d))  # the query when the chain is hidden
        layer = nn.TransformerDecoderLayer(
            d, config.n_heads, config.dim_feedforward, config.dropout, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, config.n_layers)
        self.norm = nn.LayerNorm(d)
        self.pointer = nn.Linear(d, d)
        self.duration_head = nn.Linear(d, 1)

    def forward(
        self,
        goal_text: Tensor,  # (B, text_feature_dim)
        obs_tokens: Tensor,  # (B, W, d) encoded observations of the current skill so far
        obs_valid: Tensor,  # (B, W) bool
        obs_steps: Tensor,  # (B, W) long, step index inside the skill
        slots: Tensor,  # (B, K, d) option embedding of each slot of the task's prior
        slot_valid: Tensor,  # (B, K) bool: which slots are real skills of the task
        status: Tensor,  # (B, K) long: TO_DO / DONE / UNKNOWN of each slot
        executed: Tensor,  # (B, L, d) embeddings of the options run so far (padded)
        executed_len: Tensor,  # (B,) long: how many of them are real
        chain_known: Tensor,  # (B,) bool: False hides the chain (query and status are "unknown")
    ) -> tuple[Tensor, Tensor]:
        """-> slot logits (B, K) (padding slots masked out) and the predicted log(1 + H) (B,)."""
        b, k, d = slots.shape
        g = self.goal_proj(goal_text)
        gamma, beta = self.film(g).chunk(2, dim=-1)
        fused = obs_tokens * (1 + gamma[:, None]) + beta[:, None] + self.obs_pos(obs_steps)

        status = torch.where(chain_known[:, None], status, UNKNOWN)
        order = slot_positions(k, d, slots.device)[None] + self.slot_chain(chain_codes(status, slot_valid))
        slot_tokens = slots + order  # (B, K, d)

        # LSTM over [start, e_1, ..., e_L]; its output at step n (causal) summarises the first n options.
        chain_out = self.chain_out(self.chain_lstm(torch.cat([self.chain_start.expand(b, 1, d), executed], 1))[0])
        query = chain_out.gather(1, executed_len.view(b, 1, 1).expand(b, 1, d))[:, 0]  # (B, d)
        query = torch.where(chain_known[:, None], query, self.chain_unknown.expand(b, d))

        memory = torch.cat([self.goal_token(g)[:, None], fused, slot_tokens], dim=1)  # (B, 1 + W + K, d)
        memory_pad = torch.cat([torch.zeros_like(obs_valid[:, :1]), ~obs_valid, ~slot_valid], dim=1)
        h = self.norm(self.decoder(query[:, None], memory, memory_key_padding_mask=memory_pad)[:, 0])  # (B, d)
        # Pointer over the prior's slots: each slot's token is its key.
        logits = torch.einsum("bd,bkd->bk", self.pointer(h), slot_tokens) / math.sqrt(d)
        logits = logits.masked_fill(~slot_valid, NEG_INF)
        log_duration = self.duration_head(h).squeeze(-1)  # log(1 + H)
        return logits, log_duration
