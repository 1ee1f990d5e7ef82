"""The `uniform` aligner: K equal-length segments per episode. A baseline and a sanity check, not a real aligner."""

from __future__ import annotations

import numpy as np

from .monotonic import AlignmentError, starts_to_labels
from .registry import SettinglessAligner, register_aligner


def uniform_starts(length: int, num_skills: int) -> np.ndarray:
    if length < num_skills:
        raise AlignmentError(f"cannot split {length} frames into {num_skills} non-empty skills")
    return np.floor(np.arange(num_skills) * length / num_skills).astype(np.int64)


def uniform_align(episodes: list[np.ndarray], num_skills: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    starts = [uniform_starts(len(x), num_skills) for x in episodes]
    scores = []
    for x, st in zip(episodes, starts, strict=True):
        sc = np.zeros((len(x), num_skills))
        sc[np.arange(len(x)), starts_to_labels(st, len(x))] = 1.0
        scores.append(sc)
    return starts, scores


@register_aligner
class UniformAligner(SettinglessAligner):
    name = "uniform"

    def align(self, task, skills):
        return uniform_align(task.frames, len(skills))
