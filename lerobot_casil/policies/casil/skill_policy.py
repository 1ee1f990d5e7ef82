"""The skill-conditioned low level: a small causal transformer over the recent steps, conditioned on the skill.

    [option + goal] [s_t-W+1] ... [s_start-1] [s_start] ... [s_t]    (the last W steps of the episode)
                     + "earlier"  ...  "earlier"  + "current" ... "current"   (segment embeddings)
          │             │                 │           │             │
          └─────────── causal transformer (Decision-Transformer style) ──────────┘
                                                      │             │
                   action, steps left (log(1 + remaining)) at every step of the current skill

With `action_input="state"` the action head skips the transformer in the same way: it reads [option + goal] and
each step's own observation token through a small MLP, so the actions are a function of the skill and the current
observation only (the steps-left head still reads the history, unless `termination_input="state"`).
With `termination_input="state"` the steps-left head skips the transformer: it reads [option + goal] and the
current step's observation token alone, so it cannot count the skill's steps and has to judge from the state.
The steps carry their slot in the window (0 .. W-1, the current step last; `step_positions="window"`, the
default), or with `step_positions="skill"` their index inside the skill, which lets the actions follow the
skill's clock. With window positions (or the state-read head) and `termination_clock` the in-skill step reaches
the steps-left head alone: an embedding of it is added to the head's input.

The segment embeddings (`mark_earlier_skills`) tell the transformer which steps the option token speaks for and
which only say how the last skill ended, as BERT marks its two sentences. With `skill_local_history` (the paper's
low level) the window holds only the current skill's steps, and is emptied at each switch.
"""

import torch
from torch import Tensor, nn

from lerobot_casil.policies.casil.configuration_casil import CasILConfig
from lerobot_casil.policies.common.action_head import ActionHead
from lerobot_casil.policies.common.encoders import GLU
from lerobot_casil.policies.common.sequence import CausalStepTransformer


class SkillPolicy(nn.Module):
    """Low level: causal transformer over [option token, recent steps] (the current skill's, or the episode's with
    the earlier skills' steps marked)."""

    def __init__(self, config: CasILConfig, action_dim: int):
        super().__init__()
        d = config.dim_model
        n_layers, dim_feedforward = config.low_level_size
        self.goal_proj = GLU(config.text_feature_dim, d)
        self.body = CausalStepTransformer(
            d, config.n_heads, n_layers, dim_feedforward, config.dropout,
            window=config.history_length, max_steps=config.max_skill_steps,
        )
        self.action_head = ActionHead(d, action_dim, config.action_loss, config.action_mixtures)
        self.window_positions = config.step_positions == "window"
        self.register_buffer("slot_steps", torch.arange(config.history_length), persistent=False)
        self.remaining_from_state = config.termination_input == "state"
        # Actions from the skill and the current step alone: no path from the earlier steps to the action.
        self.action_mlp = None
        if config.action_input == "state":
            self.action_mlp = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Dropout(config.dropout), nn.Linear(d, d),
                                            nn.GELU())
        # The clock goes to the steps-left head alone when the transformer's positions do not carry it.
        self.clock = None
        if config.termination_clock and (self.window_positions or self.remaining_from_state):
            self.clock = nn.Embedding(config.max_skill_steps, d)
        if self.remaining_from_state or self.clock is not None:
            self.remaining_head = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, 1))
        else:
            self.remaining_head = nn.Linear(d, 1)
        # Segment 0: a step of the current skill, 1: of an earlier one (only without the skill-local reset).
        self.segment = nn.Embedding(2, d) if config.marks_earlier_skills else None

    def condition(self, option: Tensor, goal_text: Tensor) -> Tensor:
        """The first token: option (B, d) plus the projected goal text (B, Dt). Fixed for a whole skill."""
        return option + self.goal_proj(goal_text)

    def act(self, first: Tensor, obs_tokens: Tensor, obs_valid: Tensor, obs_steps: Tensor,
            earlier: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """first (B, d), obs_* (B, W, ...) -> action head output (B, W, out), log(1 + remaining steps) (B, W).
        The head's output is the actions (B, W, A) with a regression loss; `action_head.actions` reads them in
        every case.
        `obs_steps` are in-skill step indices (clamped by the callers): the positions with in-skill positions,
        else only the clock's input; window positions are the slots of the right-aligned window (its last slot
        is the current step, in training and at run time alike). `earlier` (B, W) bool: the slots that hold an
        earlier skill's steps (read only with `mark_earlier_skills`)."""
        if self.segment is not None:
            if earlier is None:
                raise ValueError("mark_earlier_skills needs the `earlier` mask of the window's slots")
            obs_tokens = obs_tokens + self.segment(earlier.long())
        positions = obs_steps
        if self.window_positions:
            positions = self.slot_steps[-obs_tokens.shape[1]:].expand(obs_tokens.shape[0], -1)
        h = self.body(first, obs_tokens, obs_valid, positions)
        # "state": each step's own observation token plus the skill's conditioning token, no attention.
        head_input = first[:, None] + obs_tokens if self.remaining_from_state else h
        if self.clock is not None:  # how long the skill has run is evidence that it is over, not of how to act
            head_input = head_input + self.clock(obs_steps)
        action_input = h if self.action_mlp is None else self.action_mlp(first[:, None] + obs_tokens)
        return self.action_head(action_input), self.remaining_head(head_input).squeeze(-1)

    def forward(
        self, option: Tensor, goal_text: Tensor, obs_tokens: Tensor, obs_valid: Tensor, obs_steps: Tensor,
        earlier: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        return self.act(self.condition(option, goal_text), obs_tokens, obs_valid, obs_steps, earlier)
