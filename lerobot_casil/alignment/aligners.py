"""Aligners: split each demonstration of a task into that task's K prior skills, in order.

All aligners see the demonstrations of one task together and return, per episode, the K start frames of its
skills. They differ only in how they score frames against skills; the monotonic DP does the rest.

- ``uniform``: K equal-length segments. A baseline and a sanity check, not a real aligner.
- ``controller_em``: the offline default. Each skill is modelled as its own linear-Gaussian controller,
  a_t ~ N(W_k [s_t; 1], diag(v_k)), over standardised observations s_t (state and environment state) and
  actions a_t, shared across all demos of a task. Viterbi EM: segment every demo with the monotonic DP under
  the current controllers, refit each controller by ridge regression on its frames, repeat until the
  segmentation stops changing. This is hierarchical BC's "skill-conditioned action likelihood", constrained
  to the priors' order and count; it finds where the behaviour (the mapping from what is seen to what is
  done) changes, which is what a human's skill boundary usually means.
- ``hmm``: A left-to-right hidden Markov model with one diagonal-Gaussian emission per
  skill over standardised state/action features, shared across all demos of a task, fitted by Viterbi EM
  (hard EM / segmental k-means): segment with the DP, refit each skill's Gaussian on its frames, repeat. It
  uses the priors' count and order only; the texts name the segments.
- ``clip`` (the paper's, `vision_language.py`) and ``annotations`` (existing subtask rows, `annotations.py`)
  need images or language columns; `align_dataset` runs them.
"""

from __future__ import annotations

import numpy as np

from .monotonic import AlignmentError, monotonic_align, starts_to_labels

NUMERIC_ALIGNERS = ("controller_em", "hmm", "uniform")  # need only the numeric columns
ALIGNERS = (*NUMERIC_ALIGNERS, "clip", "annotations")


def uniform_starts(length: int, num_skills: int) -> np.ndarray:
    if length < num_skills:
        raise AlignmentError(f"cannot split {length} frames into {num_skills} non-empty skills")
    return np.floor(np.arange(num_skills) * length / num_skills).astype(np.int64)


def _gaussian_scores(x: np.ndarray, mean: np.ndarray, var: np.ndarray) -> np.ndarray:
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
        scores = [_gaussian_scores(x, mean, var) for x in feats]
        new_starts = [monotonic_align(sc) for sc in scores]
        converged = all(np.array_equal(a, b) for a, b in zip(starts, new_starts, strict=True))
        starts = new_starts
        if converged:
            break
    return starts, scores


def controller_em_align(
    episodes: list[np.ndarray],
    num_skills: int,
    action_dim: int,
    max_iters: int = 30,
    ridge: float = 0.1,
    init_starts: list[np.ndarray] | None = None,
    var_floor: float = 0.03,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Viterbi-EM alignment with one linear-Gaussian controller per skill (see module docstring).

    Returns the start frames and the final (T_i, K) per-frame action log-likelihoods.

    `episodes` hold (T_i, D) frames whose last `action_dim` columns are the actions. `ridge` is the ridge
    penalty per frame of a segment (0.03-0.3 gave the same fetch alignment; much smaller overfits short skills).
    `init_starts`: where EM starts (default: equal segments); a diagnostic, e.g. to start from known phases.
    `var_floor`: the smallest residual variance of a controller, in standardised action units. Without a real
    floor a skill that covers a few frames fits them almost exactly and claims a large likelihood, which pulls
    boundaries towards short, over-fitted segments; 0.03 (a residual std of 0.17 action std) raised per-frame
    accuracy on fetch from 94.5-97.1 % to 96.6-98.9 % and on kitchen from 56-61 % to 68-72 % (20/50/100
    demos) against 1e-3, and left maze unchanged (`examples/alignment_report.py`).
    """
    if action_dim <= 0:
        raise ValueError("the controller_em aligner needs the dataset's 'action' column")
    for i, x in enumerate(episodes):
        if len(x) < num_skills:
            raise AlignmentError(f"episode {i} has {len(x)} frames, fewer than its {num_skills} skills")
    allx = np.concatenate(episodes)
    mu, sd = allx.mean(0), allx.std(0) + 1e-6
    feats = [(x - mu) / sd for x in episodes]
    obs = [np.concatenate([f[:, :-action_dim], np.ones((len(f), 1))], axis=1) for f in feats]
    act = [f[:, -action_dim:] for f in feats]
    eye = np.eye(obs[0].shape[1])
    starts = init_starts if init_starts is not None else [uniform_starts(len(x), num_skills) for x in feats]
    for _ in range(max_iters):
        controllers = []
        for k in range(num_skills):
            bounds = [(list(s) + [len(o)])[k : k + 2] for s, o in zip(starts, obs, strict=True)]
            o_k = np.concatenate([o[b0:b1] for o, (b0, b1) in zip(obs, bounds, strict=True)])
            a_k = np.concatenate([a[b0:b1] for a, (b0, b1) in zip(act, bounds, strict=True)])
            w = np.linalg.solve(o_k.T @ o_k + ridge * len(o_k) * eye, o_k.T @ a_k)
            var = np.maximum((a_k - o_k @ w).var(0), var_floor)
            controllers.append((w, var))
        scores = [
            np.stack([-0.5 * (((a - o @ w) ** 2) / var + np.log(var)).sum(1) for w, var in controllers], axis=1)
            for o, a in zip(obs, act, strict=True)
        ]
        new_starts = [monotonic_align(sc) for sc in scores]
        converged = all(np.array_equal(a, b) for a, b in zip(starts, new_starts, strict=True))
        starts = new_starts
        if converged:
            break
    return starts, scores


def uniform_align(episodes: list[np.ndarray], num_skills: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    starts = [uniform_starts(len(x), num_skills) for x in episodes]
    scores = []
    for x, st in zip(episodes, starts, strict=True):
        sc = np.zeros((len(x), num_skills))
        sc[np.arange(len(x)), starts_to_labels(st, len(x))] = 1.0
        scores.append(sc)
    return starts, scores


def align_task(
    name: str, episodes: list[np.ndarray], num_skills: int, action_dim: int = 0
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Run a numeric aligner on one task's episodes: (start frames, (T_i, K) score matrices) per episode."""
    if name == "controller_em":
        return controller_em_align(episodes, num_skills, action_dim)
    if name == "uniform":
        return uniform_align(episodes, num_skills)
    if name == "hmm":
        return hmm_align(episodes, num_skills)
    raise ValueError(f"Unknown numeric aligner {name!r}; choose one of {NUMERIC_ALIGNERS}.")
