"""`align_dataset`: every episode of a LeRobotDataset split into its task's prior skills, once, cached."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from .cache import cache_key, read_cached, write_cached
from .episodes import check_episodes, group_by_task, load_episode_arrays
from .monotonic import AlignmentError
from .registry import DEFAULT_ALIGNER, DEFAULT_CLIP_MODEL, DEFAULT_NEIGHBOURS, AlignmentOptions, make_aligner
from .result import Alignment

logger = logging.getLogger(__name__)


def align_dataset(
    root: str | Path,
    features: dict,
    task_names: dict[int, str],
    task_priors: dict[str, list[str]],
    aligner: str = DEFAULT_ALIGNER,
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
        aligner: a registered aligner's name (a key of `ALIGNER_TYPES`).
        episodes: only these episode indices (default: all).
        alignment_model, camera, text_encoder, neighbours: the aligners' settings (`AlignmentOptions`).
        return_scores: also fill `Alignment.scores` with each episode's (T, K) frame-by-skill scores (the cache
            is then not read, since it holds no scores).
    Raises:
        AlignmentError: an episode is shorter than its number of skills, data are not finite, or the inputs an
            aligner needs (images, annotations) are missing.
    """
    if neighbours < 0:
        raise ValueError(f"neighbours must be >= 0, got {neighbours}")
    options = AlignmentOptions(neighbours=neighbours, alignment_model=alignment_model, camera=camera,
                               text_encoder=text_encoder)
    data = load_episode_arrays(root, features)
    if episodes is not None:
        unknown = sorted(set(episodes) - set(data))
        if unknown:
            raise AlignmentError(f"Episodes {unknown} are not in the dataset at {root}.")
        data = {ep: data[ep] for ep in episodes}
    check_episodes(root, data, task_names, task_priors)
    method = make_aligner(aligner, root, features, options)
    key = cache_key(data, task_names, task_priors, {"aligner": aligner, **method.cache_settings(list(data))})
    if use_cache and not return_scores:
        cached = read_cached(key)
        if cached is not None:
            return cached

    t0 = time.perf_counter()
    starts, scores = {}, {}
    for task, task_episodes in group_by_task(data, task_names).items():
        task_starts, task_scores = method.align(task_episodes, task_priors[task])
        for ep, s, sc in zip(task_episodes.episode_ids, task_starts, task_scores, strict=True):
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
        write_cached(key, result)
    return result
