"""The `hierarchical_hmm` aligner (the default): skills shared across demos, each demo with its own offset and trend.

A left-to-right hidden Markov model over each demo's frames, one state per prior skill, in the prior's order.
Every frame is described by its standardised numeric columns (robot state, environment state if any, action)
and by their *forward change* to the next frame (what the frame's action does: how fast and which way the robot
moves, whether the gripper closes, which object moves). Skill k of the prior emits, for frame t of demo i,

    f_t ~ N(mu_k + c_ik + b_ik * (t - tbar_ik), diag(sigma2_k))

with mu_k and sigma2_k shared by all demos of the task, c_ik demo i's own offset of skill k (a random effect,
c_ik ~ N(0, diag(tau2_k))), and b_ik its own trend in time around the segment's mean frame tbar_ik, on the
columns' levels only (their changes get none: b = 0 there).

The offsets are what make the model hold on tasks whose skills move towards places that differ from demo to
demo and are not recorded (a real dataset with only the robot's joints): a skill is then "the frames of this
demo that share one mean", where a model with only shared means sees the same distribution for every skill.
tau2 is estimated from the data (empirical Bayes: the between-demo variance of the skill's segment means, less
the part that sampling alone gives), so features whose per-skill mean is the same in every demo (a skill's
speed, its gripper command) get no offset and stay shared evidence, and features that vary get offsets in
proportion. Each demo's offset is the shrunken deviation of its segment mean, n / (n + sigma2 / tau2) x
(segment mean - mu_k).

The trends are there because a skill moves things: while it runs, a position (or an object's state) travels
from where the skill found it to where it leaves it, so a level is a ramp within the skill, not a constant
with a broad spread. With a trend, the spread sigma2_k is what is left around each demo's own line, and a
frame past the skill's end stands out as soon as it leaves the line, even where a step's change alone is
too noisy to tell. Each demo's slope is its least-squares slope in its segment, shrunk by the same empirical
Bayes rule towards the skill's mean slope beta_k: b_ik = beta_k + omega2 / (omega2 + sigma2 / S_tt) x
(slope - beta_k), where S_tt is the segment's sum of squared frame offsets from tbar and omega2 the
between-demo variance of the slopes less their sampling variance; a one-frame segment, or a skill whose
slopes do not vary between demos, takes the mean slope, and a short segment nearly does.

Fitting is hard (Viterbi) EM: the monotonic DP segments every demo under the current model, the model is refit
on the new segments, until nothing moves. EM runs from three starts, each richer model from the simpler one's
answer as well: equal segments; the segmentation of the model with shared means only (where shared evidence
such as the gripper pins the boundaries down); and the segmentation of the model with offsets and no trends.
The result with the highest cross-fitted likelihood is kept (shared parameters fitted on one half of the demos,
each frame of the other half scored under them; so a start cannot win by over-fitting). Cost per EM iteration
is linear in the number of frames x skills x features.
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
    """The emission model of one task: per skill, shared means and variances, the between-demo variance of
    its mean (tau2) and, on the trend columns, its mean slope in time (beta) and the slopes' between-demo
    variance (omega2), fitted to a segmentation by `fit`; `scores` gives every frame's log-likelihood under
    every skill, with each demo's own offsets and trends.

    trend_columns: a (D,) boolean mask of the features that get a per-demo trend (None: none; the trends also
    need `random_offsets`, since they are a demo's own)."""

    def __init__(self, num_skills: int, random_offsets: bool = True, var_floor: float = VAR_FLOOR,
                 trend_columns: np.ndarray | None = None):
        self.num_skills, self.random_offsets, self.var_floor = num_skills, random_offsets, var_floor
        self.trend_columns = trend_columns if random_offsets else None

    def _trend_mask(self, num_features: int) -> np.ndarray:
        if self.trend_columns is None:
            return np.zeros(num_features)
        return np.asarray(self.trend_columns, dtype=float)

    def fit(self, features: list[np.ndarray], labels: list[np.ndarray]) -> SkillGaussians:
        K, D = self.num_skills, features[0].shape[1]
        trend = self._trend_mask(D)
        stats = [_SegmentStats(x, lab, K, trend) for x, lab in zip(features, labels, strict=True)]
        counts = np.stack([st.counts for st in stats])  # (N, K)
        seg_means = np.stack([st.means for st in stats])  # (N, K, D)
        self.mean = (seg_means * counts[..., None]).sum(0) / counts.sum(0)[:, None]  # (K, D)
        if self.random_offsets:
            # Spread of frames around their own demo's segment mean (and, on trend columns, its own line),
            # pooled over demos; each segment's fitted slope costs one degree of freedom.
            spread = sum(st.residual_sq for st in stats)
            dof = counts.sum(0)[:, None] - (counts > 0).sum(0)[:, None] * trend[None, :]
        else:
            spread = sum(_segment_sq_dev(x, lab, self.mean, K) for x, lab in zip(features, labels, strict=True))
            dof = counts.sum(0)[:, None] * np.ones(D)
        self.var = np.maximum(spread / np.maximum(dof, 1.0), self.var_floor)  # (K, D)
        if self.random_offsets:
            # Between-demo variance of the segment means, less what sampling frames alone would give.
            between = ((seg_means - self.mean[None]) ** 2).mean(0) - (self.var[None] / counts[..., None]).mean(0)
            self.tau2 = np.maximum(between, 0.0)
            # The same for the slopes, each demo's weighted by how much time its segment spans (S_tt).
            stt = np.stack([st.time_sq for st in stats])[..., None]  # (N, K, 1)
            slopes = np.stack([st.slopes for st in stats])  # (N, K, D)
            self.beta = (slopes * stt).sum(0) / np.maximum(stt.sum(0), 1e-12)  # (K, D)
            has_slope = stt > 0
            sampling = self.var[None] / np.maximum(stt, 1e-12)
            excess = np.where(has_slope, (slopes - self.beta[None]) ** 2 - sampling, 0.0).sum(0)
            self.omega2 = np.maximum(excess / np.maximum(has_slope.sum(0), 1), 0.0) * trend  # (K, D)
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
        """(T, K) log-likelihood of each frame of one demo under each skill (with the demo's offsets and trends)."""
        centre = self.mean + self.offsets(x, label)  # (K, D), each skill's centre at its segment's mean frame
        if self.trend_columns is None or not np.any(self.trend_columns):
            return -0.5 * (((x[:, None] - centre[None]) ** 2) / self.var[None] + np.log(self.var[None])).sum(2)
        st = _SegmentStats(x, label, self.num_skills, self._trend_mask(x.shape[1]))
        sampling = self.var / np.maximum(st.time_sq[:, None], 1e-12)
        with np.errstate(divide="ignore", invalid="ignore"):
            shrink = np.where(self.omega2 > 0, self.omega2 / (self.omega2 + sampling), 0.0)
        slope = self.beta + shrink * (st.slopes - self.beta)  # (K, D); 0 off the trend columns
        # Frame t's centre under skill k: the skill's line through (tbar_k, centre_k), extended to every frame.
        t_from_mid = np.arange(len(x), dtype=float)[:, None] - st.mean_time[None, :]  # (T, K)
        line = centre[None] + slope[None] * t_from_mid[..., None]  # (T, K, D)
        return -0.5 * (((x[:, None] - line) ** 2) / self.var[None] + np.log(self.var[None])).sum(2)


class _SegmentStats:
    """Per skill, the sufficient statistics of one demo's segment: frame count, mean, mean frame index, the
    least-squares slope in time of the trend columns (0 elsewhere), and the squared residuals around it."""

    def __init__(self, x: np.ndarray, label: np.ndarray, num_skills: int, trend: np.ndarray):
        t = np.arange(len(x), dtype=float)
        self.counts = np.bincount(label, minlength=num_skills).astype(float)
        self.means = _segment_means(x, label, num_skills)
        self.mean_time = np.bincount(label, weights=t, minlength=num_skills) / np.maximum(self.counts, 1.0)
        dt = t - self.mean_time[label]  # (T,)
        dx = x - self.means[label]  # (T, D)
        self.time_sq = np.bincount(label, weights=dt * dt, minlength=num_skills)  # S_tt, (K,)
        cross = np.zeros((num_skills, x.shape[1]))
        np.add.at(cross, label, dt[:, None] * dx)
        sq = np.zeros((num_skills, x.shape[1]))
        np.add.at(sq, label, dx * dx)
        fitted = self.time_sq[:, None] > 0
        self.slopes = np.where(fitted, cross / np.maximum(self.time_sq[:, None], 1e-12), 0.0) * trend[None, :]
        self.residual_sq = sq - self.slopes * cross  # around the line on trend columns, the mean elsewhere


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
    trends: bool = True,
    var_floor: float = VAR_FLOOR,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Align a task's episodes (each (T_i, D) numeric frames) to `num_skills` ordered skills (module docstring).

    Returns the start frames and the final (T_i, K) per-frame log-likelihoods.

    Args:
        random_offsets: give each demo its own offset of every skill's mean (False: one shared mean per skill,
            a plain Gaussian HMM, which is also the second EM start; it has no trends either).
        with_changes: describe each frame also by its change to the next frame.
        trends: give each demo its own linear trend in time of every skill's levels (False: a constant mean
            per demo and skill, which is also the third EM start).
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
    if not random_offsets:
        return viterbi_em(features, equal, SkillGaussians(num_skills, False, var_floor))
    shared_starts, _ = viterbi_em(features, equal, SkillGaussians(num_skills, False, var_floor))
    starts = _best_start(features, [equal, shared_starts], SkillGaussians(num_skills, True, var_floor))
    model = SkillGaussians(num_skills, True, var_floor)
    if trends:
        # The levels are the first D columns (their changes, if any, follow).
        levels = np.arange(features[0].shape[1]) < episodes[0].shape[1]
        model = SkillGaussians(num_skills, True, var_floor, trend_columns=levels)
        starts = _best_start(features, [equal, shared_starts, starts], model)
    # Refit on every demo so the returned scores are those of the chosen segmentation.
    labels = _labels(starts, features)
    model.fit(features, labels)
    return starts, [model.scores(x, lab) for x, lab in zip(features, labels, strict=True)]


def _best_start(features, starts: list, model: SkillGaussians) -> list[np.ndarray]:
    """EM under `model` from each of `starts`; the segmentation with the highest cross-fitted likelihood."""
    found = [viterbi_em(features, s, model)[0] for s in starts]
    return found[int(np.argmax([held_out_log_likelihood(features, s, model) for s in found]))]


@register_aligner
class HierarchicalHMMAligner(SettinglessAligner):
    name = "hierarchical_hmm"

    def align(self, task, skills):
        return hierarchical_hmm_align(task.frames, len(skills))
