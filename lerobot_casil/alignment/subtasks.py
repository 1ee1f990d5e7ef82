"""LeRobot `subtask` rows: reading and writing them in a dataset's `language_persistent` column.

The schema is LeRobot 0.6's (`lerobot/datasets/language.py`): every frame of an episode carries the episode's
list of persistent rows, and a row is active from its `timestamp` until the next row of its style. Writing
keeps persistent rows of other styles (plan, memory, ...) and the `language_events` column as they were, and
is all-or-nothing: every new parquet shard and `meta/info.json` is first written completely into a staging
folder beside the dataset, and only then moved over the old files (one rename each); a failure or Ctrl-C
before that leaves the dataset untouched.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
from lerobot.datasets.language import LANGUAGE_EVENTS, LANGUAGE_PERSISTENT

from .monotonic import AlignmentError
from .result import Alignment


def read_subtask_rows(root: str | Path, features: dict) -> dict[int, list[tuple[float, str]]]:
    """{episode_index: [(timestamp, text), ...] sorted by time} from the `language_persistent` column."""
    import pyarrow.dataset as pads

    if LANGUAGE_PERSISTENT not in features:
        raise AlignmentError(
            f"The dataset at {root} has no '{LANGUAGE_PERSISTENT}' column, so the 'annotations' aligner has nothing "
            "to read. Write subtask rows first (casil-annotate, or lerobot-annotate), or use another aligner."
        )
    table = pads.dataset(Path(root) / "data", format="parquet").to_table(
        columns=["episode_index", "frame_index", LANGUAGE_PERSISTENT]
    )
    ep_idx = table["episode_index"].to_numpy()
    frame_idx = table["frame_index"].to_numpy()
    column = table[LANGUAGE_PERSISTENT]
    out = {}
    for ep in np.unique(ep_idx):
        sel = np.flatnonzero(ep_idx == ep)
        first = int(sel[np.argmin(frame_idx[sel])])  # the persistent slice is the same on every frame
        rows = column[first].as_py() or []
        subtasks = [
            (float(r["timestamp"]), r["content"]) for r in rows if r.get("style") == "subtask" and r.get("content")
        ]
        out[int(ep)] = sorted(subtasks)
    return out


def subtask_rows(alignment: Alignment, task_priors: dict[str, list[str]], timestamps: dict) -> dict[int, list]:
    """{episode: [subtask row, ...]}: one row per skill, stamped with its first frame's timestamp."""
    out = {}
    for ep, starts in alignment.starts.items():
        skills = task_priors[alignment.tasks[ep]]
        out[ep] = [
            {
                "role": "assistant",
                "content": skills[k],
                "style": "subtask",
                "timestamp": float(timestamps[ep][s]),
                "camera": None,
                "tool_calls": None,
            }
            for k, s in enumerate(starts)
        ]
    return out


def _persistent_sort_key(row: dict) -> tuple:
    return (float(row["timestamp"]), row.get("style") or "", row.get("role") or "")


def _rewrite_shard(path: Path, new_rows: dict[int, list], out_path: Path) -> None:
    """Write `path` with its subtask rows replaced by `new_rows` (other persistent rows kept) to `out_path`."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from lerobot.datasets.io_utils import write_table_one_row_group_per_episode

    table = pq.read_table(path)
    episodes = table.column("episode_index").to_pylist()
    old = table.column(LANGUAGE_PERSISTENT).to_pylist() if LANGUAGE_PERSISTENT in table.column_names else None
    per_episode: dict[int, list] = {}
    for i, ep in enumerate(episodes):
        if ep in per_episode:
            continue  # the persistent slice is the same on every frame of an episode
        old_rows = (old[i] or []) if old else []
        if ep in new_rows:
            old_rows = [r for r in old_rows if r.get("style") != "subtask"] + new_rows[ep]
        per_episode[ep] = sorted(old_rows, key=_persistent_sort_key)
    persistent = pa.array([per_episode[ep] for ep in episodes])
    if LANGUAGE_EVENTS in table.column_names:
        events = table.column(LANGUAGE_EVENTS)
    else:
        # Inferred types, as LeRobot's own annotation writer does (pyarrow cannot build its JSON extension type).
        events = pa.array([[] for _ in episodes])
    keep = [n for n in table.column_names if n not in (LANGUAGE_PERSISTENT, LANGUAGE_EVENTS)]
    new_table = pa.Table.from_arrays(
        [table.column(n) for n in keep] + [persistent, events], names=[*keep, LANGUAGE_PERSISTENT, LANGUAGE_EVENTS]
    )
    out_path.parent.mkdir(parents=True, exist_ok=True)
    write_table_one_row_group_per_episode(new_table, out_path)


def write_subtask_annotations(root: str | Path, new_rows: dict[int, list]) -> list[Path]:
    """Replace the `subtask` rows of the episodes in `new_rows`, all shards at once or not at all.

    Returns the files that were replaced.
    """
    root = Path(root)
    shards = sorted((root / "data").rglob("*.parquet"))
    if not shards:
        raise FileNotFoundError(f"No parquet files under {root / 'data'}: is {root} a LeRobotDataset v3 folder?")
    staging = root.parent / f".{root.name}.annotate-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        for shard in shards:
            _rewrite_shard(shard, new_rows, staging / shard.relative_to(root))
        info = json.loads((root / "meta" / "info.json").read_text())
        for column in (LANGUAGE_PERSISTENT, LANGUAGE_EVENTS):
            info["features"].setdefault(column, {"dtype": "language", "shape": [1], "names": None})
        (staging / "meta").mkdir(parents=True, exist_ok=True)
        (staging / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        # Everything is written: move the new files over the old ones (each rename is atomic).
        replaced = []
        for new in sorted(p for p in staging.rglob("*") if p.is_file()):
            target = root / new.relative_to(staging)
            os.replace(new, target)
            replaced.append(target)
        return replaced
    finally:
        shutil.rmtree(staging, ignore_errors=True)
