"""The cognition generator (the paper's high level): which option (skill) runs next, and for how long.

    goal text G ──GLU──► g ──► FiLM(γ, β) ──┐
    observations since the skill started ──► tokens ──► γ·x + β + position ──┐
    option chain so far ──LSTM──► query ─┐                                   │
                                         ▼                                   ▼
                  transformer decoder: query attends to [goal token, fused observation tokens, sub-goal tokens]
                                         │
                                         ├──► scores against every option's embedding ──► option logits (K of the task)
                                         └──► log(1 + H): the skill's duration
"""

import math

import torch
from torch import Tensor, nn

from lerobot_casil.policies.casil.configuration_casil import CasILConfig
from lerobot_casil.policies.common.encoders import GLU

NEG_INF = -1e9  # finite "minus infinity" for masked logits: keeps softmax / cross-entropy NaN-free


class CognitionGenerator(nn.Module):
    """F(o | G, observations since the last skill start, option chain so far), plus the duration H(t)."""

    def __init__(self, config: CasILConfig):
        super().__init__()
        d = config.dim_model
        self.goal_proj = GLU(config.text_feature_dim, config.text_embed_dim)
        self.goal_token = nn.Linear(config.text_embed_dim, d)
        self.film = nn.Linear(config.text_embed_dim, 2 * d)  # FiLM: per-channel scale and shift from G
        self.obs_pos = nn.Embedding(config.max_skill_steps, d)
        self.chain_start = nn.Parameter(torch.zeros(1, 1, d))  # the "no option yet" input of the LSTM
        self.chain_lstm = nn.LSTM(d, config.lstm_hidden_dim, batch_first=True)
        self.chain_out = nn.Linear(config.lstm_hidden_dim, d)
        layer = nn.TransformerDecoderLayer(
            d, config.n_heads, config.dim_feedforward, config.dropout, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, config.n_layers)
        self.norm = nn.LayerNorm(d)
        self.query = nn.Linear(d, d)
        self.duration_head = nn.Linear(d, 1)

    def forward(
        self,
        goal_text: Tensor,  # (B, text_feature_dim)
        obs_tokens: Tensor,  # (B, W, d) encoded observations of the current skill so far
        obs_valid: Tensor,  # (B, W) bool
        obs_steps: Tensor,  # (B, W) long, step index inside the skill
        chain: Tensor,  # (B, K, d) embeddings of the task's options in prior order
        chain_len: Tensor,  # (B,) long: how many options of the chain have been run already
        subgoal_valid: Tensor,  # (B, K) bool: which chain slots are real skills of the task
        option_emb: Tensor,  # (V, d) every option's embedding
        option_allowed: Tensor,  # (B, V) bool: options of the sample's task
        queries: Tensor | None = None,  # (B, K+1, d) chain_queries(chain), when already computed
    ) -> tuple[Tensor, Tensor]:
        """-> option logits (B, V) (options of other tasks masked out) and the predicted log(1 + H) (B,)."""
        b, d = obs_tokens.shape[0], obs_tokens.shape[-1]
        g = self.goal_proj(goal_text)
        gamma, beta = self.film(g).chunk(2, dim=-1)
        fused = obs_tokens * (1 + gamma[:, None]) + beta[:, None] + self.obs_pos(obs_steps)
        if queries is None:
            queries = self.chain_queries(chain)
        query = queries.gather(1, chain_len.view(b, 1, 1).expand(b, 1, d))  # (B, 1, d): row chain_len of each
        memory = torch.cat([self.goal_token(g)[:, None], fused, chain], dim=1)  # (B, 1 + W + K, d)
        memory_pad = torch.cat([torch.zeros_like(obs_valid[:, :1]), ~obs_valid, ~subgoal_valid], dim=1)
        h = self.norm(self.decoder(query, memory, memory_key_padding_mask=memory_pad)[:, 0])  # (B, d)
        logits = self.query(h) @ option_emb.T / math.sqrt(d)
        logits = logits.masked_fill(~option_allowed, NEG_INF)
        log_duration = self.duration_head(h).squeeze(-1)  # log(1 + H)
        return logits, log_duration

    def chain_queries(self, chain: Tensor) -> Tensor:
        """(B, K, d) option chain -> (B, K+1, d): row n is the query after the first n options have run.

        An LSTM over [start, o_1, ..., o_K]; being causal, its output at n summarises o_1..o_n only, so the
        options after n do not leak in. It depends on the task's chain alone, so run time computes it once.
        """
        b, d = chain.shape[0], chain.shape[-1]
        lstm_out, _ = self.chain_lstm(torch.cat([self.chain_start.expand(b, 1, d), chain], dim=1))
        return self.chain_out(lstm_out)
