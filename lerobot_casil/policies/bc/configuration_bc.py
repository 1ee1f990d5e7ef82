"""Configuration of the flat behavioural-cloning baseline (`--policy.type=bc`)."""

from dataclasses import dataclass

from lerobot_casil.policies.common.config import TaskConditionedConfig
from lerobot_casil.policies.common.registry import register_policy_type


@register_policy_type("bc")
@dataclass
class BCConfig(TaskConditionedConfig):
    """Configuration for BC: the paper's flat baseline, with no hierarchy, no skills and no cognition priors.

    It uses CasIL's observation encoder and a causal transformer like CasIL's low level, over the last
    `history_length` steps of the episode, conditioned on the task string (its text embedding by default, a
    learned per-task vector with task_conditioning="embedding"; see `TaskConditionedConfig`). With the
    defaults it has about as many parameters as CasIL on the same data (`benchmarks/param_counts.py` prints
    both), so a gap between them is not a matter of size.

    Args:
        tasks: see `TaskConditionedConfig`; built from its config alone with none: one task, "Do the task.".
        n_layers / dim_feedforward: 4 layers with 1536-wide feed-forward blocks by default, so the parameter
            count matches CasIL's (two transformers, an LSTM and the text projections) on the same data.

        The other fields (task_conditioning, text_encoder, history_length, dim_model, n_heads,
        image_embed_dim, vision_backbone, dropout, action_loss, optimizer_* and scheduler_*) are documented in
        `lerobot_casil.policies.common.config.TaskConditionedConfig` and `CommonPolicyConfig`.
    """

    n_layers: int = 4
    dim_feedforward: int = 1536
