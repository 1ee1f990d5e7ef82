"""Configuration of the hierarchical behavioural-cloning baseline, H-BC (`--policy.type=hbc`)."""

from dataclasses import dataclass

from lerobot_casil.policies.common.config import TaskConditionedConfig
from lerobot_casil.policies.common.registry import register_policy_type


@register_policy_type("hbc")
@dataclass
class HBCConfig(TaskConditionedConfig):
    """Configuration for H-BC: option-based hierarchical BC trained by EM (Zhang et al., 2021), the paper's
    hierarchical baseline.

    K latent options, each with its own Gaussian low-level policy pi(a | s, c), and an option-transition
    policy p(c_t | s_t, c_{t-1}), fitted by maximising the marginal likelihood of the demo actions over all
    option sequences of each `history_length`-step window (see `modeling_hbc.py`). No option labels and no
    prior texts are used; only the number of skills in the priors sets K, as in the paper.

    Args:
        history_length: Length of the demo windows the likelihood is marginalised over (the EM "episodes").
            Longer windows see more option switches; LeRobot loads each window per sample, so data loading
            grows with it. At run time H-BC needs only the current observation and the previous option.
        num_options: K. 0 (default): the number of distinct skill lines in the task's cognition-prior files
            (read once when training starts; their texts are not used), then saved here. Built from its config
            alone (no dataset): the skills of `priors_path`'s files (each with a `# task:` header), else 1.
        priors_path: Cognition-prior file or folder used only to count the skills, as for CasIL. None:
            `<dataset root>/cognition_priors/`.
        tasks: see `TaskConditionedConfig` (the task string is an input of both levels, as for BC); without a
            dataset and none given: the tasks of `priors_path`, else "Do the task.".
        n_layers / dim_model: Hidden layers and width of each MLP (the option-transition policy and the
            low-level policies); 3 x 384 by default, which gives about CasIL's parameter count.
        min_log_std / max_log_std: Range of the learned per-option, per-dimension log standard deviations of
            the low-level Gaussians (in normalised action units).

        The other fields (task_conditioning, text_encoder, image_embed_dim, vision_backbone, dropout,
        optimizer_* and scheduler_*) are documented in `lerobot_casil.policies.common.config`'s
        `TaskConditionedConfig` and `CommonPolicyConfig`; n_heads,
        dim_feedforward and action_loss are unused (H-BC's loss is the negative log marginal likelihood).
    """

    history_length: int = 16
    num_options: int = 0
    priors_path: str | None = None
    n_layers: int = 3
    dim_model: int = 384
    min_log_std: float = -5.0
    max_log_std: float = 2.0

    def __post_init__(self):
        super().__post_init__()
        if self.num_options < 0:
            raise ValueError(f"HBCConfig: num_options must be >= 0 (0 = from the priors), got {self.num_options}")
        if self.min_log_std >= self.max_log_std:
            raise ValueError(
                f"HBCConfig: min_log_std ({self.min_log_std}) must be below max_log_std ({self.max_log_std})"
            )
