"""BC: flat behavioural cloning, the paper's first baseline.

A causal transformer over the last `history_length` observations of the episode (each encoded by the same
`ObservationEncoder` CasIL uses), with the task's goal token as its first token (`GoalConditioning`: the task
string's text embedding, the same goal text CasIL reads), regresses the action at every step of the window.
No skills, no option, no cognition priors.
"""

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from torch import Tensor

from lerobot_casil.policies.bc.configuration_bc import BCConfig
from lerobot_casil.policies.common.action_head import ActionHead
from lerobot_casil.policies.common.encoders import ObservationEncoder, observation_inputs
from lerobot_casil.policies.common.goal import LEGACY_FIELD_VALUES, GoalConditioning, rename_legacy_task_table
from lerobot_casil.policies.common.history import training_frame_memory, with_history
from lerobot_casil.policies.common.loading import CheckpointLoadingMixin
from lerobot_casil.policies.common.sequence import CausalStepTransformer, push_history, window_validity
from lerobot_casil.policies.common.tasks import SINGLE_TASK, dataset_tasks
from lerobot_casil.policies.common.weight_average import WITHOUT_AVERAGE, WeightAveragingMixin


class BCPolicy(WeightAveragingMixin, CheckpointLoadingMixin, PreTrainedPolicy):
    config_class = BCConfig
    name = "bc"
    legacy_field_values = {**LEGACY_FIELD_VALUES, **WITHOUT_AVERAGE}

    def __init__(self, config: BCConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        if not config.tasks:
            # Built from its config alone (no dataset, no tasks given): one task, run whatever the env calls it.
            config.tasks = dataset_tasks(dataset_meta) if dataset_meta is not None else [SINGLE_TASK]
        d, w = config.dim_model, config.history_length
        self.obs_encoder = ObservationEncoder(config)
        self.goal = GoalConditioning(config, d, "BC")
        # Positions are window slots (0 = oldest, W-1 = now), the same in training and at run time.
        self.body = CausalStepTransformer(
            d, config.n_heads, config.n_layers, config.dim_feedforward, config.dropout, window=w, max_steps=w
        )
        self.action_head = ActionHead(d, config.action_feature.shape[0], config.action_loss, config.action_mixtures)
        self.register_buffer("slot_steps", torch.arange(w), persistent=False)
        self._frames = training_frame_memory(config, dataset_meta)
        self._register_load_state_dict_pre_hook(rename_legacy_task_table)
        self._init_weight_average()  # last: it copies every parameter
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def _head(self, goal: Tensor, tokens: Tensor, valid: Tensor) -> Tensor:
        """The action head's output at every step of the window (B, W, out); `action_head.actions` reads it."""
        steps = self.slot_steps.expand(tokens.shape[0], -1)
        return self.action_head(self.body(goal, tokens, valid, steps))

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        w = self.config.history_length
        batch = with_history(self._frames, batch)
        target = batch[ACTION]
        b = target.shape[0]
        target = target.reshape(b, w, -1)
        valid = window_validity(batch, b, w, target.device)
        tokens = self.obs_encoder(observation_inputs(batch), (b, w))
        head_out = self._head(self.goal(batch, b, target.device), tokens, valid)
        loss = self.action_head.loss(head_out, target, valid)
        return loss, {"action_loss": loss.item()}

    def reset(self):
        """Forget the observation history (call at every episode start)."""
        self._history: Tensor | None = None
        self._history_len: Tensor | None = None
        self._goal: Tensor | None = None  # (B, d) goal token of each env's task, read at the episode start

    @torch.inference_mode()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The action for this observation given the history so far, for every env: (B, 1, action_dim).
        Changes nothing: the history advances only in `select_action`."""
        return self._step(batch, commit=False)

    def _step(self, batch: dict[str, Tensor], commit: bool) -> Tensor:
        obs = observation_inputs(batch)
        first = next(iter(obs.values()))
        b, device = first.shape[0], first.device
        if self._history is None or self._history.shape[0] != b:
            w, d = self.config.history_length, self.config.dim_model
            history = torch.zeros(b, w, d, device=device)
            history_len = torch.zeros(b, dtype=torch.long, device=device)
            goal = self.goal(batch, b, device)
        else:
            history, history_len, goal = self._history, self._history_len, self._goal
        token = self.obs_encoder(obs, (b,))
        history, history_len, valid = push_history(history, history_len, token)  # new tensors, inputs unchanged
        if commit:
            self._history, self._history_len, self._goal = history, history_len, goal
        return self.action_head.actions(self._head(goal, history, valid)[:, -1:])

    @torch.inference_mode()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """The next action (B, action_dim), decided afresh at every step (closed loop); advances the history."""
        if self.training:  # switching modes walks every module (~0.4 ms), so only when needed
            self.eval()
        return self._step(batch, commit=True)[:, 0]
