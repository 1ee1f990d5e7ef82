"""Configuration of the flat behavioural-cloning baseline (`--policy.type=bc`)."""

from dataclasses import dataclass, field

from lerobot_casil.policies.common.config import CommonPolicyConfig
from lerobot_casil.policies.common.registry import register_policy_type


@register_policy_type("bc")
@dataclass
class BCConfig(CommonPolicyConfig):
    """Configuration for BC: the paper's flat baseline, with no hierarchy, no skills and no cognition priors.

    It uses CasIL's observation encoder and a causal transformer like CasIL's low level, over the last
    `history_length` steps of the episode, conditioned on a learned embedding of the task string. With the
    defaults it has about as many parameters as CasIL on the same data (`benchmarks/param_counts.py` prints
    both), so a gap between them is not a matter of size.

    Args:
        tasks: The training dataset's task strings, filled when training starts and saved with the
            checkpoint (the task embedding table is indexed by them). Leave empty for lerobot-train; a policy
            built from its config alone (no dataset) gets these tasks, or one task, "Do the task.", if empty.
        n_layers / dim_feedforward: 4 layers with 1536-wide feed-forward blocks by default, so the parameter
            count matches CasIL's (two transformers, an LSTM and the text projections) on the same data.

        The other fields (history_length, dim_model, n_heads, image_embed_dim,
        vision_backbone, dropout, action_loss, optimizer_* and scheduler_*) are documented in
        `lerobot_casil.policies.common.config.CommonPolicyConfig`.
    """

    tasks: list[str] = field(default_factory=list)
    n_layers: int = 4
    dim_feedforward: int = 1536
