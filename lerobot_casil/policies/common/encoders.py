"""Observation and text encoders shared by CasIL and the baselines, so comparisons differ only in the policy."""

from __future__ import annotations

import logging

import torch
from lerobot.utils.constants import OBS_ENV_STATE, OBS_PREFIX, OBS_STATE
from torch import Tensor, nn


def observation_inputs(batch: dict[str, Tensor]) -> dict[str, Tensor]:
    """The observation tensors of a batch, without LeRobot's `*_is_pad` masks."""
    return {k: v for k, v in batch.items() if k.startswith(OBS_PREFIX) and not k.endswith("_is_pad")}


class GLU(nn.Module):
    """Gated linear unit projection (the paper encodes task information and options with GLUs)."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.proj = nn.Linear(in_dim, 2 * out_dim)

    def forward(self, x: Tensor) -> Tensor:
        return nn.functional.glu(self.proj(x), dim=-1)


class SmallCNN(nn.Module):
    """Four strided conv layers and global average pooling: a fast image encoder for CPU training."""

    def __init__(self, out_dim: int):
        super().__init__()
        chans = [3, 32, 64, 64, 128]
        layers = []
        for cin, cout in zip(chans[:-1], chans[1:], strict=True):
            layers += [nn.Conv2d(cin, cout, 3, stride=2, padding=1), nn.GroupNorm(8, cout), nn.ReLU()]
        self.net = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(128, out_dim))

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


def make_image_backbone(name: str, out_dim: int) -> nn.Module:
    if name == "cnn":
        return SmallCNN(out_dim)
    import torchvision

    net = getattr(torchvision.models, name)(weights=None)  # never downloads weights
    net.fc = nn.Linear(net.fc.in_features, out_dim)
    return net


class ObservationEncoder(nn.Module):
    """Encodes one time step of observations (state, environment state, cameras) into a `dim_model` vector.

    Inputs have any leading shape (e.g. (B,) or (B, T)); the output is (*leading, dim_model).

    With `config.compile_image_encoders`, training-mode forward passes run each camera's backbone through
    `torch.compile` (built on the first training batch); evaluation and `select_action` stay eager, so a rollout
    at batch 1 never waits for a compilation. A backbone that cannot be compiled (no C++ compiler for
    TorchInductor, an unsupported op) logs a warning and runs eagerly.
    """

    def __init__(self, config):
        super().__init__()
        self.compile_cameras = bool(getattr(config, "compile_image_encoders", False))
        self.state_noise_std = float(getattr(config, "state_noise_std", 0.0))
        self._compiled_cameras: dict[str, object] = {}  # plain dict: the compiled wrappers hold no own weights
        self.state_keys = [k for k in (OBS_STATE, OBS_ENV_STATE) if k in (config.input_features or {})]
        self.image_keys = sorted(config.image_features)
        # Per-step shapes this policy was trained on, to turn a mismatched env or dataset into a clear error.
        self.expected_shapes = {k: tuple(config.input_features[k].shape) for k in self.state_keys + self.image_keys}
        low_dim = sum(config.input_features[k].shape[0] for k in self.state_keys)
        self.cameras = nn.ModuleDict(
            {k.replace(".", "_"): make_image_backbone(config.vision_backbone, config.image_embed_dim) for k in self.image_keys}
        )
        in_dim = low_dim + config.image_embed_dim * len(self.image_keys)
        if in_dim == 0:
            raise ValueError("No observation inputs: give observation.state, observation.environment_state or images.")
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, config.dim_model),
            nn.GELU(),
            nn.Dropout(config.dropout),
            nn.Linear(config.dim_model, config.dim_model),
        )

    def check_shapes(self, batch: dict[str, Tensor], leading: tuple[int, ...]) -> None:
        """Raise a ValueError naming the feature when an input is missing or its per-step shape is not the one
        the policy was trained on (e.g. a checkpoint evaluated on another env, images of another size)."""
        for key, shape in self.expected_shapes.items():
            if key not in batch:
                raise ValueError(f"Missing input {key!r}: this policy was trained with {sorted(self.expected_shapes)}.")
            got = tuple(batch[key].shape[len(leading):])
            if got != shape:
                raise ValueError(
                    f"Input {key!r} has per-step shape {got}, but this policy was trained on {shape}. Evaluate it on "
                    "the env (and image size) it was trained for, or train a new policy on this data."
                )

    def forward(self, batch: dict[str, Tensor], leading: tuple[int, ...]) -> Tensor:
        self.check_shapes(batch, leading)
        parts = [batch[k].reshape(*leading, -1) for k in self.state_keys]
        if self.training and self.state_noise_std > 0:
            parts = [x + self.state_noise_std * torch.randn_like(x) for x in parts]
        for k in self.image_keys:
            img = batch[k]
            # Channels-last is the layout oneDNN's CPU convolutions run fastest in (forward and backward); the
            # result is the same up to float rounding.
            flat = img.reshape(-1, *img.shape[-3:]).contiguous(memory_format=torch.channels_last)
            parts.append(self._camera(k.replace(".", "_"), flat).reshape(*leading, -1))
        return self.mlp(torch.cat(parts, dim=-1))

    def _camera(self, name: str, images: Tensor) -> Tensor:
        backbone = self.cameras[name]
        if not (self.compile_cameras and self.training):
            return backbone(images)
        first_call = name not in self._compiled_cameras
        if first_call:
            self._compiled_cameras[name] = torch.compile(backbone)
        try:
            return self._compiled_cameras[name](images)
        except Exception as err:  # compilation happens inside the first call; a later failure is a real error
            if not first_call:
                raise
            logging.warning("compile_image_encoders: torch.compile failed for camera %s (%s: %s); training with the "
                            "eager backbone instead.", name, type(err).__name__, (str(err).splitlines() or [""])[0][:200])
            self.compile_cameras = False
            return backbone(images)
