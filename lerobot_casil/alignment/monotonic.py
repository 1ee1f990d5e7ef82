"""Monotonic alignment of T frames to K ordered skills: the dynamic program every aligner shares.

Given a score matrix S (T, K), where S[t, k] says how well frame t fits skill k (a log-likelihood, or a
cosine similarity for vision-language aligners), find the segmentation 0 = b_0 < b_1 < ... < b_{K-1} < T
that assigns frames b_k .. b_{k+1}-1 to skill k and maximises the summed score. Every skill gets at least one
frame and the order is the prior order. It is a Viterbi pass over a left-to-right chain: O(T * K) time.
"""

from __future__ import annotations

import numpy as np


class AlignmentError(ValueError):
    """An episode cannot be split into its task's skills (e.g. it has fewer frames than skills)."""


def monotonic_align(scores: np.ndarray) -> np.ndarray:
    """Return the K skill start frames (b_0 = 0, strictly increasing) maximising the summed scores."""
    scores = np.asarray(scores, dtype=np.float64)
    T, K = scores.shape
    if T < K:
        raise AlignmentError(f"cannot split {T} frames into {K} non-empty skills")
    if not np.all(np.isfinite(scores)):
        raise AlignmentError("alignment scores contain NaN or inf")
    neg = -np.inf
    # best[k]: best total score of frames 0..t with frame t in skill k. came_from_prev[t, k]: whether frame t
    # opened skill k (its predecessor frame was in skill k-1) rather than continuing it.
    best = np.full(K, neg)
    best[0] = scores[0, 0]
    opened = np.zeros((T, K), dtype=bool)
    for t in range(1, T):
        stay = best
        advance = np.concatenate(([neg], best[:-1]))
        opened[t] = advance > stay
        best = np.maximum(stay, advance) + scores[t]
    # Backtrack from the last frame, which must be in the last skill.
    starts = np.zeros(K, dtype=np.int64)
    k = K - 1
    for t in range(T - 1, 0, -1):
        if k == 0:
            break
        if opened[t, k]:
            starts[k] = t
            k -= 1
    return starts


def starts_to_labels(starts: np.ndarray, length: int) -> np.ndarray:
    """Per-frame skill position (0..K-1) from skill start frames."""
    labels = np.zeros(length, dtype=np.int64)
    for k, s in enumerate(starts):
        labels[s:] = k
    return labels


def resegment(starts: list[np.ndarray], scores: list[np.ndarray]) -> tuple[list[np.ndarray], bool]:
    """Viterbi EM's segmentation step: every episode's best segmentation under `scores`, and whether none
    changed (EM has converged)."""
    new_starts = [monotonic_align(sc) for sc in scores]
    return new_starts, all(np.array_equal(a, b) for a, b in zip(starts, new_starts, strict=True))
