"""Alignment: where each prior skill starts in each training episode, computed once and cached.

`align_dataset` reads a LeRobotDataset (its numeric columns; its images for "clip"; its subtask annotations for
"annotations"), runs the configured aligner per task and returns an `Alignment` (per-episode skill start
frames). Results are cached on disk under a key that hashes the data
columns used, the priors and the aligner settings, so a second run reuses them and any change to the data or
the priors recomputes them. The cache folder is ``$CASIL_CACHE_DIR`` or ``~/.cache/lerobot_casil/alignment``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..text import embed_texts
from .aligners import ALIGNERS, DEFAULT_NEIGHBOURS, NUMERIC_ALIGNERS, align_task
from .annotations import annotation_align, read_subtask_rows
from .monotonic import AlignmentError, monotonic_align, starts_to_labels
from .vision_language import (
    DEFAULT_CLIP_MODEL,
    VisionLanguageScorer,
    clip_align,
    load_episode_images,
    pick_camera,
)

__all__ = [
    "ALIGNERS",
    "DEFAULT_CLIP_MODEL",
    "NUMERIC_ALIGNERS",
    "Alignment",
    "AlignmentError",
    "align_dataset",
    "load_episode_arrays",
    "monotonic_align",
    "starts_to_labels",
]

logger = logging.getLogger(__name__)
CACHE_VERSION = 9  # bump when an aligner's output changes for the same input
# (2: var_floor; 3: events; 4: features; 5: search; 6: var_floor 0.05; 7: neighbours; 8: skill-length floor)
ALIGNMENT_COLUMNS = ("observation.state", "observation.environment_state", "action")


@dataclass
class Alignment:
    """Per-episode skill segmentation. `starts[ep]` holds the K start frames (frame_index) of episode `ep`."""

    starts: dict[int, list[int]]
    lengths: dict[int, int]
    tasks: dict[int, str]
    aligner: str
    scores: dict[int, np.ndarray] | None = None  # (T, K) frame-by-skill scores, when asked for; never cached

    def to_json(self) -> dict:
        return {
            "version": CACHE_VERSION,
            "aligner": self.aligner,
            "episodes": {
                str(ep): {"task": self.tasks[ep], "length": self.lengths[ep], "starts": self.starts[ep]}
                for ep in sorted(self.starts)
            },
        }

    @classmethod
    def from_json(cls, d: dict) -> Alignment:
        eps = {int(k): v for k, v in d["episodes"].items()}
        return cls(
            starts={k: list(map(int, v["starts"])) for k, v in eps.items()},
            lengths={k: int(v["length"]) for k, v in eps.items()},
            tasks={k: v["task"] for k, v in eps.items()},
            aligner=d["aligner"],
        )


def cache_dir() -> Path:
    return Path(os.environ.get("CASIL_CACHE_DIR", Path.home() / ".cache" / "lerobot_casil" / "alignment"))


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


def _cache_key(episodes: dict[int, dict], task_names: dict[int, str], task_priors: dict, settings: dict) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"v": CACHE_VERSION, **settings, "priors": task_priors}, sort_keys=True).encode())
    for ep in sorted(episodes):
        h.update(f"{ep}:{task_names[episodes[ep]['task_index']]}".encode())
        h.update(np.ascontiguousarray(episodes[ep]["frames"]).tobytes())
    return h.hexdigest()[:32]


def _check_episodes(root, episodes: dict[int, dict], task_names: dict[int, str], task_priors: dict) -> None:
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


def align_dataset(
    root: str | Path,
    features: dict,
    task_names: dict[int, str],
    task_priors: dict[str, list[str]],
    aligner: str = "controller_em",
    use_cache: bool = True,
    *,
    episodes: list[int] | None = None,
    alignment_model: str = DEFAULT_CLIP_MODEL,
    camera: str | None = None,
    text_encoder: str = "hashing",
    return_scores: bool = False,
    neighbours: int = DEFAULT_NEIGHBOURS,
) -> Alignment:
    """Segment every episode of the dataset at `root` into its task's prior skills (cached).

    Args:
        root: dataset root folder (holds `data/`).
        features: the dataset's feature dict (to know which columns exist).
        task_names: {task_index: task string}.
        task_priors: {task string: [skill, ...]}.
        aligner: one of ALIGNERS.
        episodes: only these episode indices (default: all).
        alignment_model: CLIP-style checkpoint (Hub id or folder) of the "clip" aligner.
        camera: image feature of the "clip" aligner (default: the first camera).
        text_encoder: maps annotation texts that match no prior exactly ("annotations" aligner; see text.py).
        neighbours: neighbours of the "controller_em" aligner's nearest-neighbour refinement (0: off; see
            `aligners.controller_em_align`).
        return_scores: also fill `Alignment.scores` with each episode's (T, K) frame-by-skill scores (the cache
            is then not read, since it holds no scores).
    Raises:
        AlignmentError: an episode is shorter than its number of skills, data are not finite, or the inputs an
            aligner needs (images, annotations) are missing.
    """
    if aligner not in ALIGNERS:
        raise ValueError(f"Unknown aligner {aligner!r}; choose one of {ALIGNERS}.")
    if neighbours < 0:
        raise ValueError(f"neighbours must be >= 0, got {neighbours}")
    data = load_episode_arrays(root, features)
    if episodes is not None:
        unknown = sorted(set(episodes) - set(data))
        if unknown:
            raise AlignmentError(f"Episodes {unknown} are not in the dataset at {root}.")
        data = {ep: data[ep] for ep in episodes}
    _check_episodes(root, data, task_names, task_priors)
    settings = {"aligner": aligner}
    if aligner == "controller_em":
        settings.update(neighbours=neighbours)
    annotation_rows = None
    if aligner == "clip":
        camera = pick_camera(features, camera)
        settings.update(alignment_model=alignment_model, camera=camera)
    elif aligner == "annotations":
        annotation_rows = read_subtask_rows(root, features)
        settings.update(text_encoder=text_encoder, rows={str(ep): annotation_rows.get(ep, []) for ep in data})
    key = _cache_key(data, task_names, task_priors, settings)
    path = cache_dir() / f"{key}.json"
    if use_cache and not return_scores and path.is_file():
        try:
            result = Alignment.from_json(json.loads(path.read_text()))
            logger.info(f"Loaded cached alignment {path}")
            return result
        except (ValueError, KeyError, json.JSONDecodeError):
            logger.warning(f"Ignoring unreadable alignment cache {path}; recomputing.")

    t0 = time.perf_counter()
    by_task: dict[str, list[int]] = {}
    for ep, d in data.items():
        by_task.setdefault(task_names[d["task_index"]], []).append(ep)
    images = load_episode_images(root, features, camera) if aligner == "clip" else None
    scorer = VisionLanguageScorer(alignment_model) if aligner == "clip" else None
    starts: dict[int, list[int]] = {}
    scores: dict[int, np.ndarray] = {}
    for task, eps in by_task.items():
        skills = task_priors[task]
        if aligner == "clip":
            task_starts, task_scores = clip_align([images[ep] for ep in eps], skills, scorer)
        elif aligner == "annotations":
            embed = lambda texts: embed_texts(texts, text_encoder).numpy()  # noqa: E731
            task_starts, task_scores = annotation_align(
                [annotation_rows.get(ep, []) for ep in eps], [data[ep]["timestamp"] for ep in eps], skills, eps, embed
            )
        else:
            first = data[eps[0]]
            task_starts, task_scores = align_task(
                aligner,
                [data[ep]["frames"] for ep in eps],
                len(skills),
                action_dim=first["action_dim"],
                event_columns=first["env_columns"],
                neighbours=neighbours,
            )
        for ep, s, sc in zip(eps, task_starts, task_scores, strict=True):
            starts[ep] = [int(v) for v in s]
            scores[ep] = sc
    result = Alignment(
        starts=starts,
        lengths={ep: len(d["frames"]) for ep, d in data.items()},
        tasks={ep: task_names[d["task_index"]] for ep, d in data.items()},
        aligner=aligner,
        scores=scores if return_scores else None,
    )
    logger.info(f"Aligned {len(data)} episodes with the '{aligner}' aligner in {time.perf_counter() - t0:.2f}s")
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(result.to_json()))
        os.replace(tmp, path)  # atomic: a reader never sees a half-written cache file
    return result
