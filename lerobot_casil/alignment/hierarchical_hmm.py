"""The `hierarchical_hmm` aligner (the default): skills shared across demos, each demo with its own offset.

A left-to-right hidden Markov model over each demo's frames, one state per prior skill, in the prior's order.
Every frame is described by its standardised numeric columns (robot state, environment state if any, action)
and by their *forward change* to the next frame (what the frame's action does: how fast and which way the robot
moves, whether the gripper closes, which object moves). Skill k of the prior emits

    f_t ~ N(mu_k + c_ik, diag(sigma2_k))        for frame t of demo i,

with mu_k and sigma2_k shared by all demos of the task, and c_ik demo i's own offset of skill k: a random
effect, c_ik ~ N(0, diag(tau2_k)). The offsets are what make the model hold on tasks whose skills move towards
places that differ from demo to demo and are not recorded (a real dataset with only the robot's joints): a
skill is then "the frames of this demo that share one mean", where a model with only shared means sees the
same distribution for every skill. tau2 is estimated from the data (empirical Bayes: the between-demo variance
of the skill's segment means, less the part that sampling alone gives), so features whose per-skill mean is the
same in every demo (a skill's speed, its gripper command) get no offset and stay shared evidence, and features
that vary get offsets in proportion. Each demo's offset is the shrunken deviation of its segment mean,
n / (n + sigma2 / tau2) x (segment mean - mu_k).

Fitting is hard (Viterbi) EM: the monotonic DP segments every demo under the current model, the model is refit
on the new segments, until nothing moves. EM runs from two starts: equal segments, and the segmentation of
the same model without offsets (where shared evidence such as the gripper pins the boundaries down); the result
with the higher cross-fitted likelihood is kept (shared parameters fitted on one half of the demos, each frame
of the other half scored under them; so a start cannot win by over-fitting). Cost per EM iteration is linear in
the number of frames x skills x features.
"""

from __future__ import annotations

import numpy as np

from .monotonic import AlignmentError, resegment, starts_to_labels
from .registry import SettinglessAligner, register_aligner
from .uniform import uniform_starts

VAR_FLOOR = 0.05  # smallest variance of a feature within a skill, in standard deviations squared
MAX_ITERS = 50


def frame_features(episodes: list[np.ndarray], with_changes: bool = True) -> list[np.ndarray]:
    """Per episode, (T_i, 2D): each frame's D columns and their change to the next frame (0 for the last
    frame), each feature standardised over the task's frames (constant features become 0)."""
    if with_changes:
        episodes = [np.concatenate([x, np.diff(x, axis=0, append=x[-1:])], axis=1) for x in episodes]
    allx = np.concatenate(episodes)
    mean, std = allx.mean(0), allx.std(0)
    std = np.where(std > 1e-9, std, 1.0)
    return [(x - mean) / std for x in episodes]


class SkillGaussians:
    """The emission model of one task: per skill, shared means and variances and the between-demo variance of
    its mean (tau2), fitted to a segmentation by `fit`; `scores` gives every frame's log-likelihood under every
    skill, with each demo's own offsets."""

    def __init__(self, num_skills: int, random_offsets: bool = True, var_floor: float = VAR_FLOOR):
        self.num_skills, self.random_offsets, self.var_floor = num_skills, random_offsets, var_floor

    def fit(self, features: list[np.ndarray], labels: list[np.ndarray]) -> SkillGaussians:
        K = self.num_skills
        counts = np.array([np.bincount(lab, minlength=K) for lab in labels], dtype=float)  # (N, K)
        seg_means = np.stack([_segment_means(x, lab, K) for x, lab in zip(features, labels, strict=True)])  # (N,K,D)
        self.mean = (seg_means * counts[..., None]).sum(0) / counts.sum(0)[:, None]  # (K, D)
        if self.random_offsets:
            # Spread of frames around their own demo's segment mean, pooled over demos.
            spread = sum(_segment_sq_dev(x, lab, m, K) for x, lab, m in zip(features, labels, seg_means, strict=True))
        else:
            spread = sum(_segment_sq_dev(x, lab, self.mean, K) for x, lab in zip(features, labels, strict=True))
        self.var = np.maximum(spread / counts.sum(0)[:, None], self.var_floor)  # (K, D)
        if self.random_offsets:
            # Between-demo variance of the segment means, less what sampling frames alone would give.
            between = ((seg_means - self.mean[None]) ** 2).mean(0) - (self.var[None] / counts[..., None]).mean(0)
            self.tau2 = np.maximum(between, 0.0)
        return self

    def offsets(self, x: np.ndarray, label: np.ndarray) -> np.ndarray:
        """(K, D) offsets of one demo under its segmentation `label`: shrunken deviations of its segment means."""
        if not self.random_offsets:
            return np.zeros_like(self.mean)
        counts = np.bincount(label, minlength=self.num_skills).astype(float)[:, None]
        with np.errstate(divide="ignore"):
            ratio = np.where(self.tau2 > 0, self.var / np.maximum(self.tau2, 1e-300), np.inf)
        shrink = counts / (counts + ratio)
        return shrink * (_segment_means(x, label, self.num_skills) - self.mean)

    def scores(self, x: np.ndarray, label: np.ndarray) -> np.ndarray:
        """(T, K) log-likelihood of each frame of one demo under each skill (with the demo's offsets)."""
        centre = self.mean + self.offsets(x, label)  # (K, D)
        return -0.5 * (((x[:, None] - centre[None]) ** 2) / self.var[None] + np.log(self.var[None])).sum(2)


def _segment_means(x: np.ndarray, label: np.ndarray, num_skills: int) -> np.ndarray:
    counts = np.bincount(label, minlength=num_skills).astype(float)
    sums = np.zeros((num_skills, x.shape[1]))
    np.add.at(sums, label, x)
    return sums / np.maximum(counts, 1.0)[:, None]


def _segment_sq_dev(x: np.ndarray, label: np.ndarray, centre: np.ndarray, num_skills: int) -> np.ndarray:
    out = np.zeros((num_skills, x.shape[1]))
    np.add.at(out, label, (x - centre[label]) ** 2)
    return out


def _labels(starts, features):
    return [starts_to_labels(s, len(x)) for s, x in zip(starts, features, strict=True)]


def viterbi_em(features, starts, model: SkillGaussians, max_iters: int = MAX_ITERS):
    """Hard EM from `starts` to convergence (or `max_iters`): segmentations and their final (T_i, K) scores."""
    for _ in range(max_iters):
        labels = _labels(starts, features)
        model.fit(features, labels)
        scores = [model.scores(x, lab) for x, lab in zip(features, labels, strict=True)]
        starts, converged = resegment(starts, scores)
        if converged:
            break
    return starts, scores


def held_out_log_likelihood(features, starts, model: SkillGaussians) -> float:
    """Each frame's log-likelihood under its skill, with the shared parameters fitted on the other half of the
    demos (odd/even); 0 with a single demo."""
    labels = _labels(starts, features)
    index = np.arange(len(features))
    total = 0.0
    for fold in range(2):
        train, test = index[index % 2 != fold], index[index % 2 == fold]
        if not len(train) or not len(test):
            continue
        model.fit([features[i] for i in train], [labels[i] for i in train])
        for i in test:
            sc = model.scores(features[i], labels[i])
            total += sc[np.arange(len(sc)), labels[i]].sum()
    return float(total)


def hierarchical_hmm_align(
    episodes: list[np.ndarray],
    num_skills: int,
    random_offsets: bool = True,
    with_changes: bool = True,
    var_floor: float = VAR_FLOOR,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Align a task's episodes (each (T_i, D) numeric frames) to `num_skills` ordered skills (module docstring).

    Returns the start frames and the final (T_i, K) per-frame log-likelihoods.

    Args:
        random_offsets: give each demo its own offset of every skill's mean (False: one shared mean per skill,
            a plain Gaussian HMM, which is also the second EM start).
        with_changes: describe each frame also by its change to the next frame.
        var_floor: the smallest within-skill variance (standardised units); without one, a skill covering a few
            nearly identical frames claims an unbounded likelihood.
    """
    for i, x in enumerate(episodes):
        if len(x) < num_skills:
            raise AlignmentError(f"episode {i} has {len(x)} frames, fewer than its {num_skills} skills")
    if num_skills == 1:
        return [np.zeros(1, dtype=np.int64) for _ in episodes], [np.zeros((len(x), 1)) for x in episodes]
    features = frame_features(episodes, with_changes)
    equal = [uniform_starts(len(x), num_skills) for x in features]
    model = SkillGaussians(num_skills, random_offsets, var_floor)
    candidates = [viterbi_em(features, equal, model)]
    if random_offsets:
        shared_starts, _ = viterbi_em(features, equal, SkillGaussians(num_skills, False, var_floor))
        candidates.append(viterbi_em(features, shared_starts, model))
        values = [held_out_log_likelihood(features, starts, model) for starts, _ in candidates]
        best = candidates[int(np.argmax(values))]
        # Refit on every demo so the returned scores are those of the chosen segmentation.
        labels = _labels(best[0], features)
        model.fit(features, labels)
        return best[0], [model.scores(x, lab) for x, lab in zip(features, labels, strict=True)]
    return candidates[0]


@register_aligner
class HierarchicalHMMAligner(SettinglessAligner):
    name = "hierarchical_hmm"

    def align(self, task, skills):
        return hierarchical_hmm_align(task.frames, len(skills))
