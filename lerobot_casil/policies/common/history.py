"""History windows from memory: the training dataset's frames kept in RAM, windows gathered by `index`.

With `history_from_memory` (the default) a policy asks LeRobot's dataset for the current frame only (its
`observation_delta_indices` / `action_delta_indices` are None), and `FrameMemory.with_history` turns each
batch back into what LeRobot's `delta_timestamps` path would have delivered: every observation key and the
action as (B, W, ...) windows of the last W frames, with `<key>_is_pad` masks where a window reaches before
its episode's first frame (those slots repeat the first frame, as LeRobot's do), normalized by LeRobot's own
`NormalizerProcessorStep` with the dataset's stats, as the policy's preprocessor normalizes the current frame.
Decoding and stacking W frames per sample through `datasets` is what made loading the larger part of a
training step; a gather from a tensor costs microseconds.

Memory: frames x (state + environment state + action dims) x 4 bytes, plus frames x C x H x W bytes per camera
(images are kept as uint8 and decoded once, episode by episode: `lerobot_casil.camera_frames`). When that exceeds `history_memory_limit_gb`, building the policy
raises and says to train with `--policy.history_from_memory=false` (LeRobot then loads the windows itself).
The windows are the dataset's stored frames: LeRobot's training-time image augmentation
(`--dataset.image_transforms.enable=true`) reaches only the current frame, so use `history_from_memory=false`
with it.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch
from lerobot.processor import NormalizerProcessorStep
from lerobot.processor.converters import batch_to_transition, transition_to_batch
from lerobot.utils.constants import ACTION, OBS_PREFIX
from torch import Tensor

logger = logging.getLogger(__name__)


class DatasetTooLargeForMemory(MemoryError):
    """The training dataset's frames do not fit in `history_memory_limit_gb`."""


def history_keys(config) -> list[str]:
    """The keys that carry a history window: the policy's observation inputs and the action."""
    return [k for k in config.input_features if k.startswith(OBS_PREFIX)] + [ACTION]


def memory_bytes(dataset_meta, keys: list[str]) -> int:
    """Bytes `FrameMemory` needs for these keys of the dataset: float32 numbers, uint8 images."""
    total = 0
    for key in keys:
        feature = dataset_meta.features[key]
        per_frame = int(np.prod(feature["shape"]))
        total += per_frame * (1 if feature["dtype"] in ("image", "video") else 4)
    return total * dataset_meta.total_frames


class FrameMemory:
    """Every frame of a LeRobotDataset's history keys, indexed by the dataset's global `index`."""

    def __init__(self, dataset_meta, config, window: int, limit_gb: float):
        self.window = window
        self.keys = history_keys(config)
        missing = [k for k in self.keys if k not in dataset_meta.features]
        if missing:
            raise ValueError(f"The dataset at {dataset_meta.root} has no {missing} for the policy's inputs.")
        need = memory_bytes(dataset_meta, self.keys)
        if need > limit_gb * 1e9:
            raise DatasetTooLargeForMemory(
                f"Keeping the {dataset_meta.total_frames} frames of {dataset_meta.root} in memory for the history "
                f"windows needs {need / 1e9:.1f} GB, over history_memory_limit_gb={limit_gb}. Train with "
                "--policy.history_from_memory=false (LeRobot then loads each window from disk), or raise the limit."
            )
        self.image_keys = [k for k in self.keys if dataset_meta.features[k]["dtype"] in ("image", "video")]
        t0 = time.perf_counter()
        self.frames, index, episode = self._read_numeric(dataset_meta, [k for k in self.keys if k not in self.image_keys])
        if self.image_keys:
            shapes = {k: tuple(config.input_features[k].shape) for k in self.image_keys}  # (C, H, W)
            self.frames.update(self._read_images(dataset_meta, shapes, len(index)))
        from_index = dict(
            zip(dataset_meta.episodes["episode_index"], dataset_meta.episodes["dataset_from_index"], strict=True)
        )
        self.episode_start = torch.tensor([int(from_index[int(e)]) for e in episode], dtype=torch.long)
        features = {k: config.input_features[k] if k != ACTION else config.output_features[ACTION] for k in self.keys}
        self.normalize = NormalizerProcessorStep(
            features=features, norm_map=config.normalization_mapping, stats=dataset_meta.stats
        )
        self.offsets = torch.arange(1 - window, 1)
        logger.info(f"History windows from memory: {len(index)} frames, {need / 1e6:.1f} MB, "
                    f"read in {time.perf_counter() - t0:.1f} s")

    @staticmethod
    def _read_numeric(dataset_meta, keys: list[str]) -> tuple[dict[str, Tensor], np.ndarray, np.ndarray]:
        import pyarrow.dataset as pads

        table = pads.dataset(dataset_meta.root / "data", format="parquet").to_table(
            columns=["index", "episode_index", *keys]
        )
        index = table["index"].to_numpy()
        order = np.argsort(index)
        if not np.array_equal(index[order], np.arange(len(index))):
            raise ValueError(f"The dataset at {dataset_meta.root} does not index its frames 0..N-1; train it with "
                             "--policy.history_from_memory=false.")
        frames = {}
        for key in keys:
            values = np.asarray(table[key].to_pylist(), dtype=np.float32)[order]
            frames[key] = torch.from_numpy(values.reshape(len(index), *dataset_meta.features[key]["shape"]))
        return frames, index[order], table["episode_index"].to_numpy()[order]

    @staticmethod
    def _read_images(dataset_meta, shapes: dict[str, tuple], n: int) -> dict[str, Tensor]:
        """Each camera's frames decoded once, episode by episode (image or video features), kept as uint8."""
        from lerobot_casil.camera_frames import episode_frames

        out = {k: torch.empty((n, *shape), dtype=torch.uint8) for k, shape in shapes.items()}
        t0, last = time.perf_counter(), time.perf_counter()
        for key in shapes:
            done = 0
            for _, index, frames in episode_frames(dataset_meta, key):
                if tuple(frames.shape[1:]) != shapes[key]:
                    raise ValueError(f"Camera {key!r} of the dataset at {dataset_meta.root} decodes to frames of "
                                     f"shape {tuple(frames.shape[1:])}, but its features say {shapes[key]}.")
                out[key][torch.from_numpy(index)] = frames
                done += len(index)
                if time.perf_counter() - last > 10:
                    logger.info(f"decoding {key} for the history windows: {done}/{n} frames "
                                f"({time.perf_counter() - t0:.0f} s)")
                    last = time.perf_counter()
        return out

    def with_history(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """`batch` (current frames, already normalized) with every history key as its normalized (B, W, ...)
        window and `<key>_is_pad` masks, as LeRobot's `delta_timestamps` loading and the preprocessor give."""
        index = batch["index"].long().view(-1).cpu()
        query = index[:, None] + self.offsets  # (B, W) dataset index of each window slot
        start = self.episode_start[index][:, None]
        pad = query < start
        query = torch.maximum(query, start)  # before the episode: its first frame, as LeRobot pads
        device = batch[ACTION].device
        raw = {}
        for key in self.keys:
            values = self.frames[key][query]
            raw[key] = values.float() / 255.0 if key in self.image_keys else values
        transition = self.normalize(batch_to_transition({k: v.to(device) for k, v in raw.items()}))
        windows = transition_to_batch(transition)
        out = dict(batch)
        for key in self.keys:
            out[key] = windows[key]
            out[f"{key}_is_pad"] = pad.to(device)
        return out


def training_frame_memory(config, dataset_meta) -> FrameMemory | None:
    """The training dataset's `FrameMemory` when the policy gathers its own history (None otherwise, or when
    there is no dataset: a policy loaded for inference)."""
    if dataset_meta is None or not config.history_from_memory:
        return None
    return FrameMemory(dataset_meta, config, config.history_length, config.history_memory_limit_gb)


def with_history(frames: FrameMemory | None, batch: dict[str, Tensor]) -> dict[str, Tensor]:
    """A training batch with its history windows: LeRobot's own when it loaded them, else from `frames`."""
    if batch[ACTION].dim() != 2:  # (B, W, A): LeRobot's delta_timestamps windows
        return batch
    if frames is None:
        raise RuntimeError(
            "This batch holds single frames but the policy keeps no dataset frames to build its history windows "
            "from: build it with its training dataset (lerobot-train does), or set history_from_memory=false so "
            "LeRobot's dataset loads the windows."
        )
    return frames.with_history(batch)

