"""Every frame of one camera of a LeRobotDataset, decoded once, episode by episode, as uint8.

Reading a camera through `LeRobotDataset.__getitem__` one frame at a time is what a training step does, but for
a whole dataset it is slow: for a video feature every call seeks back to a keyframe and decodes forward again.
The alignment (the `clip` aligner) and the in-memory history windows want every frame once, in order, so
they read them here instead:

- `image` features (PNG bytes in the parquet files): the bytes of each frame, decoded with PIL, as LeRobot's
  dataset decodes them;
- `video` features (MP4 files, what `lerobot-record` writes): all timestamps of an episode in one call to
  LeRobot's own `decode_video_frames` (torchcodec, or pyav where torchcodec cannot load), which decodes
  the episode's stretch of the file once, front to back.

Either way the frames equal what `LeRobotDataset[i]` returns (times 255), one episode in memory at a time.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

CAMERA_DTYPES = ("image", "video")


class CameraFramesError(ValueError):
    """A camera's frames could not be decoded (a missing or damaged video file); names the file and episode."""


def episode_frames(dataset_meta, camera: str) -> Iterator[tuple[int, np.ndarray, Tensor]]:
    """(episode_index, global frame indices (T,), uint8 frames (T, C, H, W)) for each episode, in frame order."""
    feature = dataset_meta.features.get(camera)
    if feature is None or feature["dtype"] not in CAMERA_DTYPES:
        raise ValueError(f"{camera!r} is not a camera feature of the dataset at {dataset_meta.root}.")
    import pyarrow.dataset as pads

    root = Path(dataset_meta.root)
    columns = ["index", "episode_index", "frame_index", "timestamp"]
    if feature["dtype"] == "image":
        columns.append(camera)
    table = pads.dataset(root / "data", format="parquet").to_table(columns=columns)
    index = table["index"].to_numpy()
    episode = table["episode_index"].to_numpy()
    order = np.lexsort((table["frame_index"].to_numpy(), episode))
    cells = table[camera].to_pylist() if feature["dtype"] == "image" else None
    timestamps = table["timestamp"].to_numpy()
    for ep in np.unique(episode):
        rows = order[episode[order] == ep]
        if cells is not None:
            frames = torch.stack([_decode_png(cells[i]) for i in rows])
        else:
            frames = _decode_video_episode(dataset_meta, camera, int(ep), timestamps[rows].tolist())
        yield int(ep), index[rows], frames


def _decode_png(cell: dict) -> Tensor:
    from PIL import Image

    with Image.open(io.BytesIO(cell["bytes"])) as img:
        return torch.from_numpy(np.asarray(img.convert("RGB"))).permute(2, 0, 1).contiguous()


def _decode_video_episode(dataset_meta, camera: str, episode_index: int, timestamps: list[float]) -> Tensor:
    from lerobot.datasets.video_utils import decode_video_frames

    ep = dataset_meta.episodes[episode_index]
    start = ep[f"videos/{camera}/from_timestamp"]  # the episode's offset in a file shared by several episodes
    path = Path(dataset_meta.root) / dataset_meta.get_video_file_path(episode_index, camera)
    tolerance_s = 1e-4  # LeRobotDataset's default
    try:
        # backend None: LeRobot's own choice, torchcodec where it loads, else pyav.
        frames = decode_video_frames(path, [start + t for t in timestamps], tolerance_s, None, return_uint8=True)
    except Exception as err:  # FileNotFoundError, the decoder's own errors, LeRobot's FrameTimestampError
        raise CameraFramesError(
            f"Could not decode camera {camera!r} of episode {episode_index} from {path} ({type(err).__name__}: "
            f"{err}). The video file is missing or damaged: restore it, or drop the episode "
            "(lerobot-edit-dataset --operation.type=delete_episodes)."
        ) from err
    if len(frames) != len(timestamps):
        raise CameraFramesError(f"Camera {camera!r} of episode {episode_index}: {path} gave {len(frames)} frames "
                                f"for the episode's {len(timestamps)}.")
    return frames.to(torch.uint8)
