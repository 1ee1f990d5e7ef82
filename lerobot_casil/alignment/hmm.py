"""The `hmm` aligner: a left-to-right hidden Markov model with one diagonal-Gaussian emission per skill.

The emissions model standardised state/action features and are shared across all demos of a task; they are
fitted by Viterbi EM (hard EM, segmental k-means): segment with the monotonic DP, refit each skill's Gaussian
on its frames, repeat. It uses the priors' count and order only; the texts name the segments.
"""

from __future__ import annotations

import numpy as np

from .monotonic import AlignmentError, resegment
from .registry import SettinglessAligner, register_aligner
from .uniform import uniform_starts


def gaussian_scores(x: np.ndarray, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
    """Diagonal-Gaussian log-likelihood of each frame under each skill: (T, D) x (K, D) -> (T, K)."""
    diff = x[:, None, :] - mean[None]
    return -0.5 * ((diff**2) / var[None] + np.log(var[None])).sum(-1)


def hmm_align(
    episodes: list[np.ndarray], num_skills: int, max_iters: int = 30, var_floor: float = 1e-2
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Viterbi-EM alignment of a task's episodes (each (T_i, D) features) into `num_skills` ordered skills.

    Returns the start frames and the final (T_i, K) per-frame log-likelihoods."""
    for i, x in enumerate(episodes):
        if len(x) < num_skills:
            raise AlignmentError(f"episode {i} has {len(x)} frames, fewer than its {num_skills} skills")
    allx = np.concatenate(episodes)
    mu, sd = allx.mean(0), allx.std(0) + 1e-6
    feats = [(x - mu) / sd for x in episodes]
    starts = [uniform_starts(len(x), num_skills) for x in feats]
    for _ in range(max_iters):
        sums = np.zeros((num_skills, allx.shape[1]))
        sq = np.zeros_like(sums)
        counts = np.zeros(num_skills)
        for x, s in zip(feats, starts, strict=True):
            bounds = list(s) + [len(x)]
            for k in range(num_skills):
                seg = x[bounds[k] : bounds[k + 1]]
                sums[k] += seg.sum(0)
                sq[k] += (seg**2).sum(0)
                counts[k] += len(seg)
        mean = sums / counts[:, None]
        var = np.maximum(sq / counts[:, None] - mean**2, var_floor)
        scores = [gaussian_scores(x, mean, var) for x in feats]
        starts, converged = resegment(starts, scores)
        if converged:
            break
    return starts, scores


@register_aligner
class HMMAligner(SettinglessAligner):
    name = "hmm"

    def align(self, task, skills):
        return hmm_align(task.frames, len(skills))
