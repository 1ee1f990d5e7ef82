"""Configuration of the CasIL policy (`--policy.type=casil`)."""

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig

from lerobot_casil.alignment.aligners import ALIGNERS
from lerobot_casil.text import MINILM_ID


@PreTrainedConfig.register_subclass("casil")
@dataclass
class CasILConfig(PreTrainedConfig):
    """Configuration for CasIL: a cognition generator choosing skills and a skill-conditioned low-level policy.

    Defaults follow the paper's hyperparameter table where it gives one (image embedding 128, text embedding 256,
    transformer 2 layers / dim 128 / 4 heads, dropout 0.1, Adam at lr 5e-4 with warm-up), sized to train on a
    CPU; the paper's 2048-d LSTM memory is 128 here.

    Args:
        history_length: The longest skill-local history (in steps) the low-level transformer and the cognition
            generator see: the current step plus up to `history_length - 1` earlier steps of the *current*
            skill (steps of earlier skills are masked out).
        priors_path: Cognition-prior file or folder (format and task matching: `lerobot_casil/priors.py`).
            None: `<dataset root>/cognition_priors/`, where `casil-collect` writes them.
        task_priors: {task string: [skill text, ...]}, filled from the prior files when training starts and
            saved with the checkpoint, so evaluation and `from_pretrained` need no prior files. Leave empty.
        text_encoder: Text model for the goal and skill texts: a Hub id or local folder of a `transformers`
            text model, or "hashing" (built-in, no weights, no semantics). Used only when training starts;
            the embeddings are stored in the checkpoint.
        text_feature_dim: Width of the stored text embeddings; filled when training starts.
        aligner: How training demos are split into the prior skills: one of "controller_em" (default,
            offline), "hmm", "uniform" (see `lerobot_casil/alignment/aligners.py`).
        use_alignment_cache: Reuse a cached alignment of the same data, priors and aligner.
        dim_model: Width of the transformers and of all tokens.
        n_heads: Attention heads of both transformers.
        n_layers: Layers of the low-level transformer and of the cognition generator's transformer.
        dim_feedforward: Feed-forward width inside the transformer layers.
        text_embed_dim: Width text embeddings are projected to (by a GLU) before they are used.
        image_embed_dim: Width of each camera's image embedding.
        lstm_hidden_dim: Hidden size of the LSTM that embeds the option chain (the paper's "memory").
        vision_backbone: "cnn" (a small 4-layer CNN trained from scratch) or a torchvision ResNet name
            ("resnet18", ...), initialised randomly (no weights are downloaded).
        dropout: Dropout in the transformers and encoders.
        max_skill_steps: Largest in-skill step index that gets its own position embedding (later steps share
            the last one).
        cognition_weight: epsilon of the paper: weight of the cognition cross-entropy. 0 gives "CasIL w/o
            Cognition": options are latent, chosen by straight-through Gumbel-softmax and learned only
            through the action loss (the aligned segments still decide when options switch); the cognition
            loss and accuracy are still reported.
        termination_weight: Weight of the remaining-duration regression (low level) and the skill-duration
            regression (cognition generator), both needed at run time to end skills.
        chain_dropout: Probability, per training sample, of hiding the option chain from the generator, so it
            also learns to recognise the skill from the observations and the goal.
        gumbel_temperature: Temperature of the straight-through Gumbel-softmax (w/o-cognition mode).
        termination_threshold: At run time a skill ends when the low level predicts fewer than this many
            remaining steps.
        max_duration_factor: A skill is also ended after this many times the duration the generator predicted
            for it (a safety net if the termination head never fires).
        action_loss: "mse" (Gaussian likelihood) or "l1".
        optimizer_lr / optimizer_weight_decay / optimizer_grad_clip_norm: Adam settings.
        scheduler_warmup_steps / scheduler_decay_steps / scheduler_decay_lr: Linear warm-up then cosine decay.
    """

    n_obs_steps: int = 1
    history_length: int = 8

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    # Cognition priors and text.
    priors_path: str | None = None
    task_priors: dict[str, list[str]] = field(default_factory=dict)
    text_encoder: str = MINILM_ID
    text_feature_dim: int = 0
    aligner: str = "controller_em"
    use_alignment_cache: bool = True

    # Architecture.
    dim_model: int = 128
    n_heads: int = 4
    n_layers: int = 2
    dim_feedforward: int = 512
    text_embed_dim: int = 256
    image_embed_dim: int = 128
    lstm_hidden_dim: int = 128
    vision_backbone: str = "cnn"
    dropout: float = 0.1
    max_skill_steps: int = 512

    # Losses.
    cognition_weight: float = 1.0
    termination_weight: float = 0.1
    chain_dropout: float = 0.2
    gumbel_temperature: float = 1.0
    action_loss: str = "mse"

    # Inference.
    termination_threshold: float = 0.5
    max_duration_factor: float = 2.0

    # Training preset.
    optimizer_lr: float = 5e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    scheduler_warmup_steps: int = 10
    scheduler_decay_steps: int = 30_000
    scheduler_decay_lr: float = 5e-5

    def __post_init__(self):
        super().__post_init__()
        if self.history_length < 1:
            raise ValueError(f"history_length must be >= 1, got {self.history_length}")
        if self.n_obs_steps != 1:
            raise ValueError("CasIL reads its history through `history_length`; n_obs_steps must be 1.")
        if self.dim_model % self.n_heads != 0:
            raise ValueError(f"dim_model ({self.dim_model}) must be divisible by n_heads ({self.n_heads})")
        if self.aligner not in ALIGNERS:
            raise ValueError(f"aligner must be one of {ALIGNERS}, got {self.aligner!r}")
        if self.cognition_weight < 0:
            raise ValueError(f"cognition_weight must be >= 0, got {self.cognition_weight}")
        if not 0.0 <= self.chain_dropout < 1.0:
            raise ValueError(f"chain_dropout must be in [0, 1), got {self.chain_dropout}")
        if self.action_loss not in ("mse", "l1"):
            raise ValueError(f"action_loss must be 'mse' or 'l1', got {self.action_loss!r}")
        if self.vision_backbone != "cnn" and not self.vision_backbone.startswith("resnet"):
            raise ValueError(f"vision_backbone must be 'cnn' or a torchvision ResNet, got {self.vision_backbone!r}")
        for task, skills in self.task_priors.items():
            if not skills:
                raise ValueError(f"task_priors[{task!r}] is empty: every task needs at least one skill.")

    def validate_features(self) -> None:
        if self.action_feature is None:
            raise ValueError("CasIL needs an 'action' output feature.")
        if not (self.robot_state_feature or self.env_state_feature or self.image_features):
            raise ValueError(
                "CasIL needs at least one of observation.state, observation.environment_state or an image input."
            )

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps,
            num_decay_steps=self.scheduler_decay_steps,
            peak_lr=self.optimizer_lr,
            decay_lr=self.scheduler_decay_lr,
        )

    @property
    def observation_delta_indices(self) -> list[int]:
        return list(range(1 - self.history_length, 1))

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(1 - self.history_length, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None
