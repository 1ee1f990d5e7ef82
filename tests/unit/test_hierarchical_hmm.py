"""The default aligner on synthetic tasks built here: skills that differ only in speed, only in the gripper, only
in where (per demo, unrecorded) they go, or only in which way a noisy walk drifts; and the mutations that break
each case."""

import numpy as np
import pytest

from lerobot_casil.alignment import DEFAULT_ALIGNER, AlignmentError
from lerobot_casil.alignment.hierarchical_hmm import hierarchical_hmm_align


def _boundary_errors(found, true):
    return np.array([np.abs(np.asarray(f)[1:] - np.asarray(t)[1:]) for f, t in zip(found, true, strict=True)])


def _episodes(rng, num_demos, make_skill, num_skills, with_action=True):
    """Demos of `num_skills` skills of 12-30 frames; make_skill(k, x, frames) -> (next positions, commands)."""
    episodes, starts = [], []
    for _ in range(num_demos):
        x = rng.uniform(-1, 1, 3)
        state, action, s = [], [], []
        for k in range(num_skills):
            s.append(len(state))
            for u in make_skill(k, rng.integers(12, 31)):
                state.append(np.r_[x, u[3:]])  # position, then any extra robot state (gripper)
                action.append(u)
                x = x + 0.04 * u[:3] + rng.normal(0, 0.002, 3)
        cols = [np.array(state), np.array(action)] if with_action else [np.array(state)]
        episodes.append(np.concatenate(cols, axis=1))
        starts.append(np.array(s))
    return episodes, starts


def _speed_only(rng, num_demos=20, with_action=True):
    speeds = [0.3, 1.0, 0.5]  # along +x; nothing else differs

    def skill(k, n):
        return [np.r_[speeds[k] + rng.normal(0, 0.03), rng.normal(0, 0.03, 2), 1.0] for _ in range(n)]

    return _episodes(rng, num_demos, skill, 3, with_action)


def _gripper_only(rng, num_demos=20):
    direction = rng.normal(size=3)

    def skill(k, n):  # the same motion throughout; the gripper closes for the middle skill
        return [np.r_[0.5 * direction + rng.normal(0, 0.1, 3), -1.0 if k == 1 else 1.0] for _ in range(n)]

    return _episodes(rng, num_demos, skill, 3)


def _hidden_targets(rng, num_demos=20):
    """Each skill steers towards a place drawn per demo and not recorded: the data hold only the robot's position
    and velocity (which lags the command) and the commands."""

    def make_demo():
        targets = rng.uniform(-1, 1, (3, 3))
        x, v = rng.uniform(-1, 1, 3), np.zeros(3)
        frames, s = [], []
        for k in range(3):
            s.append(len(frames))
            for _ in range(rng.integers(12, 31)):
                u = targets[k] - x
                u = u / max(1.0, np.linalg.norm(u))  # proportional control, saturated
                frames.append(np.r_[x, v, u])
                v = v + 0.3 * (u - v)
                x = x + 0.08 * v + rng.normal(0, 0.002, 3)
        return np.array(frames), np.array(s)

    pairs = [make_demo() for _ in range(num_demos)]
    return [p[0] for p in pairs], [p[1] for p in pairs]


def test_it_is_the_default():
    assert DEFAULT_ALIGNER == "hierarchical_hmm"


@pytest.mark.parametrize("case", [_speed_only, _gripper_only])
def test_boundaries_within_two_frames(case):
    episodes, true = case(np.random.default_rng(0))
    found, scores = hierarchical_hmm_align(episodes, 3)
    errors = _boundary_errors(found, true)
    assert errors.mean() < 1.0 and np.percentile(errors, 95) <= 2, errors
    assert [s.shape for s in scores] == [(len(x), 3) for x in episodes]


def test_speed_alone_from_positions_needs_the_frame_changes_or_the_trends():
    """No action column: speed shows only in how positions move, which the frame changes read (a step's length)
    and so do the trends of the levels (a skill's slope in time). With either the boundaries are found; with
    neither (mutation: constant levels, no changes) they are lost."""
    episodes, true = _speed_only(np.random.default_rng(1), with_action=False)
    found, _ = hierarchical_hmm_align(episodes, 3)
    assert _boundary_errors(found, true).mean() < 1.0
    for reader in (dict(with_changes=False), dict(trends=False)):
        one_reader, _ = hierarchical_hmm_align(episodes, 3, **reader)
        assert _boundary_errors(one_reader, true).mean() < 1.0, reader
    mutated, _ = hierarchical_hmm_align(episodes, 3, with_changes=False, trends=False)
    assert _boundary_errors(mutated, true).mean() > 3.0


def _noisy_drift(rng, num_demos=20, step_noise=0.04, drift=0.02):
    """A walk in the plane whose drift turns back and forth: +drift, -drift, +drift per step on both axes, under
    step noise twice the drift. One step says little about which way the walk goes; a skill's slope in time
    says it clearly."""
    episodes, starts = [], []
    for _ in range(num_demos):
        x, frames, s = rng.uniform(-1, 1, 2), [], []
        for sign in (1, -1, 1):
            s.append(len(frames))
            for _ in range(rng.integers(15, 31)):
                step = sign * drift + rng.normal(0, step_noise, 2)
                frames.append(np.r_[x, step])  # the position and the step taken (the action)
                x = x + step
        episodes.append(np.array(frames))
        starts.append(np.array(s))
    return episodes, starts


def test_a_drift_hidden_in_step_noise_needs_the_trends():
    """Each skill's levels as a line in time (the trend) find where the drift turns; with a constant mean per
    demo and skill (mutation) the turning frames near the extremes fit either skill and the boundaries wander."""
    episodes, true = _noisy_drift(np.random.default_rng(0))
    found, _ = hierarchical_hmm_align(episodes, 3)
    mutated, _ = hierarchical_hmm_align(episodes, 3, trends=False)
    assert _boundary_errors(found, true).mean() < 1.5
    assert _boundary_errors(mutated, true).mean() > 3.0


def test_unrecorded_per_demo_targets_need_the_random_offsets():
    """Without each demo's own offset (mutation: a plain Gaussian HMM of the same features) every skill looks
    alike across demos and the boundaries are lost."""
    episodes, true = _hidden_targets(np.random.default_rng(2))
    found, _ = hierarchical_hmm_align(episodes, 3)
    mutated, _ = hierarchical_hmm_align(episodes, 3, random_offsets=False)
    assert _boundary_errors(found, true).mean() < 1.5 and np.mean(_boundary_errors(found, true) <= 2) > 0.9
    assert _boundary_errors(mutated, true).mean() > 4.0


def test_offsets_stay_off_features_that_do_not_vary_between_demos():
    """Empirical Bayes: where each skill's mean is the same in every demo (the speed-only task), the estimated
    between-demo variance is ~0, so the shrinkage leaves no room for per-demo offsets."""
    from lerobot_casil.alignment.hierarchical_hmm import SkillGaussians, frame_features
    from lerobot_casil.alignment.monotonic import starts_to_labels

    episodes, true = _speed_only(np.random.default_rng(3))
    feats = frame_features(episodes)
    labels = [starts_to_labels(s, len(x)) for s, x in zip(true, feats, strict=True)]
    model = SkillGaussians(3).fit(feats, labels)
    speed = 4  # the commanded x-speed: the first action column, after position (3) and gripper (1)
    assert model.tau2[:, speed].max() < 0.05 * model.var[:, speed].min()
    position = 0  # where each demo starts is random: its segment means do vary between demos
    assert model.tau2[:, position].min() > model.var[:, position].max()


def test_single_skill_and_short_episodes():
    episodes, _ = _speed_only(np.random.default_rng(4), num_demos=3)
    starts, scores = hierarchical_hmm_align(episodes, 1)
    assert all(list(s) == [0] for s in starts)
    with pytest.raises(AlignmentError, match="fewer than its 3 skills"):
        hierarchical_hmm_align([episodes[0][:2]], 3)


def test_one_demo_aligns():
    episodes, true = _gripper_only(np.random.default_rng(5), num_demos=1)
    found, _ = hierarchical_hmm_align(episodes, 3)
    assert _boundary_errors(found, true).mean() <= 2
