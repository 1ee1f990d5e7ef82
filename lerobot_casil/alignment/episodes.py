"""Reading a LeRobotDataset's numeric columns for alignment, grouped by episode, and checking them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .monotonic import AlignmentError
from .registry import TaskEpisodes

ALIGNMENT_COLUMNS = ("observation.state", "observation.environment_state", "action")


def load_episode_arrays(root: str | Path, features: dict) -> dict[int, dict]:
    """Read the numeric columns used for alignment from a dataset's parquet files, grouped by episode.

    Returns {episode_index: {"task_index": int, "frames": (T, D) float array sorted by frame_index,
    "action_dim": number of trailing action columns in "frames", "env_columns": (start, stop) of the
    environment-state columns in "frames", or None}}.
    """
    import pyarrow.dataset as pads

    cols = [c for c in ALIGNMENT_COLUMNS if c in features]
    if not cols:
        raise AlignmentError(f"The dataset at {root} has none of the columns {ALIGNMENT_COLUMNS} needed for alignment.")
    table = pads.dataset(Path(root) / "data", format="parquet").to_table(
        columns=["index", "episode_index", "frame_index", "timestamp", "task_index", *cols]
    )
    ep_idx = table["episode_index"].to_numpy()
    frame_idx = table["frame_index"].to_numpy()
    task_idx = table["task_index"].to_numpy()
    index = table["index"].to_numpy()
    timestamp = table["timestamp"].to_numpy()
    parts = []
    for c in cols:
        try:
            arr = np.asarray(table[c].to_pylist(), dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise AlignmentError(
                f"Column {c!r} of the dataset at {root} is not numeric (type {table[c].type}): {e}. "
                "States and actions must be numbers (float arrays of a fixed size)."
            ) from e
        parts.append(arr.reshape(len(arr), -1))
    # Actions last: aligners that model actions given observations split the columns at `action_dim`.
    frames = np.concatenate(parts, axis=1)
    action_dim = parts[-1].shape[1] if cols[-1] == "action" else 0
    env_columns = None
    if "observation.environment_state" in cols:
        at = cols.index("observation.environment_state")
        start = sum(p.shape[1] for p in parts[:at])
        env_columns = (start, start + parts[at].shape[1])
    out: dict[int, dict] = {}
    for ep in np.unique(ep_idx):
        sel = np.flatnonzero(ep_idx == ep)
        sel = sel[np.argsort(frame_idx[sel])]
        out[int(ep)] = {
            "task_index": int(task_idx[sel[0]]),
            "index": index[sel],
            "timestamp": timestamp[sel].astype(np.float64),
            "frames": frames[sel],
            "action_dim": action_dim,
            "env_columns": env_columns,
        }
    return out


def check_episodes(root, episodes: dict[int, dict], task_names: dict[int, str], task_priors: dict) -> None:
    for ep, d in episodes.items():
        if not np.all(np.isfinite(d["frames"])):
            raise AlignmentError(
                f"Episode {ep} of the dataset at {root} has NaN or inf in {ALIGNMENT_COLUMNS}; clean or drop it."
            )
        task = task_names[d["task_index"]]
        k = len(task_priors[task])
        if len(d["frames"]) < k:
            raise AlignmentError(
                f"Episode {ep} of the dataset at {root} has {len(d['frames'])} frames, fewer than the {k} skills "
                f"of its task {task!r}: each skill needs at least one frame. Drop the episode or shorten the prior file."
            )


def group_by_task(data: dict[int, dict], task_names: dict[int, str]) -> dict[str, TaskEpisodes]:
    """{task string: its episodes}, each task's episodes in dataset order."""
    by_task: dict[str, list[int]] = {}
    for ep, d in data.items():
        by_task.setdefault(task_names[d["task_index"]], []).append(ep)
    out = {}
    for task, eps in by_task.items():
        first = data[eps[0]]
        out[task] = TaskEpisodes(
            episode_ids=eps,
            frames=[data[ep]["frames"] for ep in eps],
            timestamps=[data[ep]["timestamp"] for ep in eps],
            action_dim=first["action_dim"],
            env_columns=first["env_columns"],
        )
    return out
