"""Settings every policy of this package shares, so CasIL and its baselines differ only where they should."""

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamConfig, OptimizerConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig

from lerobot_casil.policies.common.action_head import ACTION_LOSSES
from lerobot_casil.text import MINILM_ID


@OptimizerConfig.register_subclass("adam_fused")
@dataclass
class FusedAdamConfig(AdamConfig):
    """LeRobot's `adam` optimizer config with PyTorch's fused Adam kernel (`torch.optim.Adam(fused=True)`).

    The same update rule; the fused kernel updates every parameter tensor in one call instead of about ten small
    element-wise ops per tensor, which on a CPU costs more than the small policies' forward pass. Registered
    under its own name so that a `train_config.json` that names it loads back (`lerobot-train --resume`).
    """

    fused: bool = True


@dataclass
class CommonPolicyConfig(PreTrainedConfig):
    """Observation encoders, transformer sizes, action loss and the Adam + warm-up/cosine training preset.

    Not a policy type itself: `CasILConfig`, `BCConfig` and `HBCConfig` extend it.

    Args:
        history_length: Steps of observation (and action) history each training sample carries: the current
            step plus `history_length - 1` earlier ones. Each policy documents how it uses them.
        history_from_memory: Training only. True: LeRobot's dataset delivers the current frame only and the
            policy gathers each sample's history window from the training dataset's frames kept in memory
            (`lerobot_casil.policies.common.history`): the same batches, without decoding W frames per sample.
            False: LeRobot loads the windows itself (`delta_timestamps`); needed with LeRobot's image
            augmentation, which the in-memory windows do not see.
        history_memory_limit_gb: The most memory `history_from_memory` may use (frames x numeric dims x 4
            bytes + frames x pixels per camera); a larger dataset is a clear error at the start of training.
        dim_model: Width of every token and hidden layer.
        n_heads: Attention heads of the transformers.
        n_layers: Layers of each transformer (or MLP, for H-BC).
        dim_feedforward: Feed-forward width inside the transformer layers.
        image_embed_dim: Width of each camera's image embedding.
        vision_backbone: "cnn" (a small 4-layer CNN trained from scratch) or a torchvision ResNet name
            ("resnet18", ...), initialised randomly (no weights are downloaded).
        compile_image_encoders: Training only: run the camera backbones through `torch.compile` (TorchInductor;
            needs a C++ compiler on CPU, falls back to eager with a warning). The first training step waits for
            the compilation (seconds to a minute); later image steps are cheaper. No effect without cameras.
        dropout: Dropout in the transformers and encoders.
        state_noise_std: Training only: Gaussian noise of this standard deviation, in normalised units, added
            independently to every step of the low-dimensional inputs (`observation.state`,
            `observation.environment_state`) of every training sample, so the policy also learns what to do a
            little off the demos' states, where its own rollouts drift (aimed at the covariate shift of few demos;
            on the benchmark envs it did not help: docs/history.md). Targets are not noised; evaluation and
            `select_action` see the inputs as they are. 0: off.
        action_loss: How the action head is trained (`lerobot_casil.policies.common.action_head`): "mse" or
            "l1" regression of the (normalised) actions, or "gmm", the log-likelihood of a mixture of
            `action_mixtures` Gaussians, acting by the mean of the component most likely in that state (for
            demos that do different things from about the same state; on the benchmark's scripted kitchen
            demos both "l1" and "gmm" did worse than "mse": docs/history.md). H-BC uses its own Gaussian
            likelihood.
        action_mixtures: Components of the "gmm" action head (no effect with "mse" / "l1").
        optimizer_lr / optimizer_weight_decay / optimizer_grad_clip_norm: Adam settings.
        optimizer_fused: Use PyTorch's fused Adam kernel (the same update, far fewer small ops per step). False
            gives LeRobot's plain `adam` (for a device without the fused kernel).
        scheduler_warmup_steps / scheduler_decay_steps / scheduler_decay_lr: Linear warm-up then cosine decay.
        ema_decay: Weight averaging (`lerobot_casil.policies.common.weight_average`): after every optimizer
            step an exponential moving average of the weights moves towards them by 1 - `ema_decay` (about the
            last 1 / (1 - `ema_decay`) steps count), and the policy acts with the average in eval mode, so its
            rollouts do not hang on the noise of the last minibatches. Checkpoints hold both weight sets (twice
            the file size); `lerobot-eval --policy.ema_decay=0` acts with the trained weights of such a
            checkpoint, and a checkpoint saved without an average acts with its trained weights whatever this
            is. The average starts as a copy of the weights and warms up (decay min(`ema_decay`, t / (10 + t))
            at update t), so a short training averages over its own few steps. 0: off.
    """

    n_obs_steps: int = 1
    history_length: int = 8
    history_from_memory: bool = True
    history_memory_limit_gb: float = 8.0

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    dim_model: int = 128
    n_heads: int = 4
    n_layers: int = 2
    dim_feedforward: int = 512
    image_embed_dim: int = 128
    vision_backbone: str = "cnn"
    compile_image_encoders: bool = False
    dropout: float = 0.1
    state_noise_std: float = 0.0
    action_loss: str = "mse"
    action_mixtures: int = 5

    optimizer_lr: float = 5e-4
    optimizer_weight_decay: float = 0.0
    optimizer_grad_clip_norm: float = 10.0
    optimizer_fused: bool = True
    scheduler_warmup_steps: int = 10
    scheduler_decay_steps: int = 30_000
    scheduler_decay_lr: float = 5e-5
    ema_decay: float = 0.999

    def __post_init__(self):
        super().__post_init__()
        name = type(self).__name__
        if self.history_length < 1:
            raise ValueError(f"{name}: history_length must be >= 1, got {self.history_length}")
        if self.n_obs_steps != 1:
            raise ValueError(f"{name} reads its history through `history_length`; n_obs_steps must be 1.")
        if self.dim_model % self.n_heads != 0:
            raise ValueError(f"{name}: dim_model ({self.dim_model}) must be divisible by n_heads ({self.n_heads})")
        if self.history_memory_limit_gb <= 0:
            raise ValueError(f"{name}: history_memory_limit_gb must be > 0, got {self.history_memory_limit_gb}")
        if not self.state_noise_std >= 0:  # also rejects NaN
            raise ValueError(f"{name}: state_noise_std must be >= 0, got {self.state_noise_std}")
        if self.n_layers < 1:
            raise ValueError(f"{name}: n_layers must be >= 1, got {self.n_layers}")
        if self.action_loss not in ACTION_LOSSES:
            raise ValueError(f"{name}: action_loss must be one of {ACTION_LOSSES}, got {self.action_loss!r}")
        if self.action_mixtures < 1:
            raise ValueError(f"{name}: action_mixtures must be >= 1, got {self.action_mixtures}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"{name}: ema_decay must be in [0, 1) (0: no weight averaging), got {self.ema_decay}")
        if self.vision_backbone != "cnn" and not self.vision_backbone.startswith("resnet"):
            raise ValueError(
                f"{name}: vision_backbone must be 'cnn' or a torchvision ResNet, got {self.vision_backbone!r}"
            )

    def validate_features(self) -> None:
        name = type(self).__name__.removesuffix("Config")
        if self.action_feature is None:
            raise ValueError(f"{name} needs an 'action' output feature.")
        if not (self.robot_state_feature or self.env_state_feature or self.image_features):
            raise ValueError(
                f"{name} needs at least one of observation.state, observation.environment_state or an image input."
            )

    def get_optimizer_preset(self) -> AdamConfig:
        return (FusedAdamConfig if self.optimizer_fused else AdamConfig)(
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
    def observation_delta_indices(self) -> list[int] | None:
        """None with `history_from_memory`: the policy gathers the window itself (current frame only)."""
        return None if self.history_from_memory else list(range(1 - self.history_length, 1))

    @property
    def action_delta_indices(self) -> list[int] | None:
        return None if self.history_from_memory else list(range(1 - self.history_length, 1))

    @property
    def reward_delta_indices(self) -> None:
        return None


@dataclass
class TaskConditionedConfig(CommonPolicyConfig):
    """`CommonPolicyConfig` plus the baselines' task input (`lerobot_casil.policies.common.goal`).

    Args:
        tasks: The training dataset's task strings, filled when training starts and saved with the checkpoint.
            Leave empty for lerobot-train; a policy built from its config alone (no dataset) gets these tasks
            (or its type's default, documented there).
        task_conditioning: "text" (default): the policy reads the task string's embedding by `text_encoder`,
            the same goal-text input CasIL gets, so a task never seen in training is a new input, not an
            error. "embedding": one learned vector per training task (only those tasks can run).
        text_encoder: Text model for the task strings ("text" mode): a Hub id or local folder of a
            `transformers` text model, or "hashing" (built-in, no weights, no semantics). The training tasks'
            embeddings are stored in the checkpoint; a new task is embedded when it first shows up.
        text_feature_dim: Width of the stored text embeddings; filled when training starts.
    """

    tasks: list[str] = field(default_factory=list)
    task_conditioning: str = "text"
    text_encoder: str = MINILM_ID
    text_feature_dim: int = 0

    def __post_init__(self):
        super().__post_init__()
        if self.task_conditioning not in ("text", "embedding"):
            raise ValueError(f"{type(self).__name__}: task_conditioning must be 'text' or 'embedding', "
                             f"got {self.task_conditioning!r}")
