"""The skill-conditioned low level: a small causal transformer over the steps of the current skill.

    [option + goal] [s_start] [s_start+1] ... [s_t]     (only the current skill's steps; earlier ones masked)
          │             │          │             │
          └─────── causal transformer (Decision-Transformer style) ───────┘
                        │          │             │
                   action, steps left (log(1 + remaining)) at every step

With `termination_input="state"` the steps-left head skips the transformer: it reads [option + goal] and the
current step's observation token alone, so it cannot count the skill's steps and has to judge from the state.
"""

from torch import Tensor, nn

from lerobot_casil.policies.casil.configuration_casil import CasILConfig
from lerobot_casil.policies.common.encoders import GLU
from lerobot_casil.policies.common.sequence import CausalStepTransformer


class SkillPolicy(nn.Module):
    """Low level: causal transformer over [option token, s_start, ..., s_t] of the current skill."""

    def __init__(self, config: CasILConfig, action_dim: int):
        super().__init__()
        d = config.dim_model
        self.goal_proj = GLU(config.text_feature_dim, d)
        self.body = CausalStepTransformer(
            d, config.n_heads, config.n_layers, config.dim_feedforward, config.dropout,
            window=config.history_length, max_steps=config.max_skill_steps,
        )
        self.action_head = nn.Linear(d, action_dim)
        self.remaining_from_state = config.termination_input == "state"
        if self.remaining_from_state:
            self.remaining_head = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, 1))
        else:
            self.remaining_head = nn.Linear(d, 1)

    def condition(self, option: Tensor, goal_text: Tensor) -> Tensor:
        """The first token: option (B, d) plus the projected goal text (B, Dt). Fixed for a whole skill."""
        return option + self.goal_proj(goal_text)

    def act(self, first: Tensor, obs_tokens: Tensor, obs_valid: Tensor, obs_steps: Tensor) -> tuple[Tensor, Tensor]:
        """first (B, d), obs_* (B, W, ...) -> actions (B, W, A), log(1 + remaining steps) (B, W)."""
        h = self.body(first, obs_tokens, obs_valid, obs_steps)
        # "state": each step's own observation token plus the skill's conditioning token, no attention.
        head_input = first[:, None] + obs_tokens if self.remaining_from_state else h
        return self.action_head(h), self.remaining_head(head_input).squeeze(-1)

    def forward(
        self, option: Tensor, goal_text: Tensor, obs_tokens: Tensor, obs_valid: Tensor, obs_steps: Tensor
    ) -> tuple[Tensor, Tensor]:
        return self.act(self.condition(option, goal_text), obs_tokens, obs_valid, obs_steps)
