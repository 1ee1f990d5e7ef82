import itertools
import json

import numpy as np
import pytest

from lerobot_casil.alignment import AlignmentError, align_dataset, monotonic_align, starts_to_labels
from lerobot_casil.alignment.controller_em import controller_em_align, event_features
from lerobot_casil.alignment.uniform import uniform_starts


def brute_force(scores):
    t, k = scores.shape
    best, best_starts = -np.inf, None
    for cut in itertools.combinations(range(1, t), k - 1):
        starts = np.array((0, *cut))
        total = scores[np.arange(t), starts_to_labels(starts, t)].sum()
        if total > best:
            best, best_starts = total, starts
    return best_starts


@pytest.mark.parametrize("seed", range(5))
def test_monotonic_dp_is_optimal(seed):
    rng = np.random.default_rng(seed)
    scores = rng.normal(size=(9, 3))
    assert np.array_equal(monotonic_align(scores), brute_force(scores))


def test_dp_gives_k_nonempty_ordered_segments():
    starts = monotonic_align(np.random.default_rng(0).normal(size=(50, 6)))
    assert starts[0] == 0 and np.all(np.diff(starts) > 0) and starts[-1] < 50


def test_too_short_episode_raises():
    with pytest.raises(AlignmentError, match="3 frames"):
        monotonic_align(np.zeros((3, 4)))
    with pytest.raises(AlignmentError):
        uniform_starts(3, 4)


def _meta(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/casil_fetch", root=root)
    tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
    return meta, tasks


def frame_accuracy(alignment, root):
    phases = json.loads((root / "expert_phases.json").read_text())
    accs = []
    for ep, starts in alignment.starts.items():
        true = np.array(phases[str(ep)])
        accs.append((starts_to_labels(np.array(starts), len(true)) == true).mean())
    return float(np.mean(accs))


def test_controller_em_finds_the_expert_phases(fetch_dataset):
    from lerobot_casil.bench.envs.fetch import FETCH_PRIORS, FETCH_TASK

    meta, tasks = _meta(fetch_dataset)
    priors = {FETCH_TASK: FETCH_PRIORS}
    em = align_dataset(fetch_dataset, meta.features, tasks, priors, aligner="controller_em", use_cache=False)
    uniform = align_dataset(fetch_dataset, meta.features, tasks, priors, aligner="uniform", use_cache=False)
    assert frame_accuracy(em, fetch_dataset) > 0.9
    assert frame_accuracy(em, fetch_dataset) > frame_accuracy(uniform, fetch_dataset)


def _object_episodes(seed: int, n: int = 12):
    """Two skills whose controllers differ but whose actions are noisy (actions alone place the boundary only
    roughly) and two objects: the first moves in the 8 frames before the true boundary, the second in the 8
    frames after it. Columns: 3 robot dims, the environment state (object 1, object 2, a dim that jitters every
    frame, a fixed goal), 2 actions. Returns the episodes and the true boundaries."""
    rng = np.random.default_rng(seed)
    gains = 0.5 * rng.normal(size=(2, 3, 2))
    episodes, bounds = [], []
    for _ in range(n):
        T = int(rng.integers(60, 80))
        b = int(rng.integers(20, T - 20))
        robot = rng.normal(size=(T, 3))
        obj1, obj2 = np.zeros(T), np.zeros(T)
        obj1[b - 8 : b] = 0.1
        obj2[b : b + 8] = 0.1
        env = np.stack([np.cumsum(obj1), np.cumsum(obj2), rng.normal(size=T), np.full(T, 0.5)], axis=1)
        skill = (np.arange(T) >= b).astype(int)
        act = np.einsum("td,tda->ta", robot, gains[skill]) + rng.normal(size=(T, 2))
        episodes.append(np.concatenate([robot, env, act], axis=1))
        bounds.append(b)
    return episodes, bounds


def test_event_dims_are_the_objects_that_move_now_and_then():
    episodes, _ = _object_episodes(0)
    events = event_features(episodes, num_skills=2, columns=(3, 7))
    assert events is not None and events[0].shape[1] == 2  # the two objects; not the jitter, not the fixed goal
    for e in events:  # normalised: each object's whole motion in an episode is about one unit
        np.testing.assert_allclose(e.sum(0), 1.0, rtol=0.2)
    assert event_features([x[:, [0, 1, 2, 5, 6, 7, 8]] for x in episodes], 2, (3, 5)) is None  # jitter + fixed


@pytest.mark.parametrize("seed", [0, 1, 2])  # seed 2 needs the p(d | k) stage: under p(k | d) alone, skill 1 takes both
def test_event_term_puts_each_objects_motion_in_one_skill(seed):
    episodes, bounds = _object_episodes(seed)
    with_events, _ = controller_em_align(episodes, 2, action_dim=2, event_columns=(3, 7))
    without, _ = controller_em_align(episodes, 2, action_dim=2)
    assert [int(s[1]) for s in with_events] == bounds
    assert sum(int(s[1]) == b for s, b in zip(without, bounds, strict=True)) <= len(bounds) // 2  # actions alone


@pytest.mark.parametrize("seed", [0, 5])  # seeds where EM alone, started 25 frames late, stays there
def test_boundary_search_frees_a_boundary_that_em_leaves_a_sub_motion_away(seed):
    """Started with the boundary past both objects' motion, EM keeps both motions in skill 0 (each frame's
    move alone does not pay); shifting the boundary in every episode at once, then refitting, does."""
    episodes, bounds = _object_episodes(seed)
    late = [np.array([0, min(b + 25, len(x) - 2)]) for x, b in zip(episodes, bounds, strict=True)]
    kwargs = dict(action_dim=2, event_columns=(3, 7), init_starts=late)
    searched, _ = controller_em_align(episodes, 2, **kwargs)  # default: on, as the task has >= K event dims
    stuck, _ = controller_em_align(episodes, 2, search=False, **kwargs)
    error = lambda starts: np.mean([abs(int(st[1]) - b) for st, b in zip(starts, bounds, strict=True)])  # noqa: E731
    assert error(searched) == 0.0
    assert error(stuck) >= 10.0


def test_boundary_search_is_off_without_event_dims(monkeypatch):
    import lerobot_casil.alignment.controller_em as aligners

    monkeypatch.setattr(aligners, "_boundary_search", lambda *a, **k: pytest.fail("search ran without events"))
    episodes, _ = _object_episodes(0)
    controller_em_align(episodes, 2, action_dim=2)  # no event columns
    one_object = [x[:, [0, 1, 2, 3, 5, 6, 7, 8]] for x in episodes]  # object 1 only: 1 event dim < K = 2
    controller_em_align(one_object, 2, action_dim=2, event_columns=(3, 6))


def test_cache_is_reused_and_invalidated_by_new_priors(fetch_dataset, tmp_path, monkeypatch):
    from lerobot_casil.alignment import ALIGNER_TYPES, DEFAULT_ALIGNER

    DefaultAligner = ALIGNER_TYPES[DEFAULT_ALIGNER]

    monkeypatch.setenv("CASIL_CACHE_DIR", str(tmp_path))
    meta, tasks = _meta(fetch_dataset)
    task = tasks[0]
    calls = []
    real = DefaultAligner.align
    monkeypatch.setattr(DefaultAligner, "align", lambda *a, **k: calls.append(1) or real(*a, **k))
    priors = {task: ["A.", "B.", "C.", "D."]}
    first = align_dataset(fetch_dataset, meta.features, tasks, priors)
    second = align_dataset(fetch_dataset, meta.features, tasks, priors)
    assert len(calls) == 1 and first.starts == second.starts
    align_dataset(fetch_dataset, meta.features, tasks, {task: ["A.", "B.", "C."]})
    assert len(calls) == 2
    assert len(list(tmp_path.glob("*.json"))) == 2


@pytest.mark.parametrize("seed", [0, 1])
def test_random_features_let_controllers_be_nonlinear(seed):
    """Two skills whose actions are +-(|s|^2 - 2) of a 2-D state: no linear map of s (nor a bias) tells them
    apart, the default random Fourier features do."""
    rng = np.random.default_rng(seed)
    episodes, bounds = [], []
    for _ in range(10):
        T = int(rng.integers(60, 80))
        b = int(rng.integers(20, T - 20))
        s = rng.normal(size=(T, 2))
        a = np.where(np.arange(T) < b, 1.0, -1.0) * ((s**2).sum(1) - 2.0) + 0.1 * rng.normal(size=T)
        episodes.append(np.concatenate([s, a[:, None]], axis=1))
        bounds.append(b)
    # neighbours=0: the nearest-neighbour refinement would also fix the linear controllers' segmentation here
    nonlinear, _ = controller_em_align(episodes, 2, action_dim=1, neighbours=0)
    linear, _ = controller_em_align(episodes, 2, action_dim=1, random_features=0, neighbours=0)
    error = lambda starts: np.mean([abs(int(st[1]) - b) for st, b in zip(starts, bounds, strict=True)])  # noqa: E731
    assert error(nonlinear) <= 0.5
    assert error(linear) > 5


@pytest.mark.parametrize("num_folds", [2, 5, 6])
def test_neighbour_controllers_never_use_a_frame_to_predict_itself(num_folds, monkeypatch):
    """With actions that are pure noise, a 1-nearest-neighbour controller that could see the frame itself would
    predict it exactly (error 0); cross-fitted on the other folds' episodes (6: one episode per fold), its error
    is that of two independent unit normals (about 2)."""
    import lerobot_casil.alignment.controller_em as aligners

    monkeypatch.setattr(aligners, "NEIGHBOUR_FOLDS", num_folds)
    rng = np.random.default_rng(0)
    inputs = [rng.normal(size=(50, 3)) for _ in range(6)]
    actions = [rng.normal(size=(50, 2)) for _ in range(6)]
    model = aligners._NeighbourModel(inputs, actions, num_skills=2, neighbours=1, var_floor=0.05)
    starts = [np.array([0, 25])] * 6
    assert 1.5 < model.held_out_error(starts) < 2.5


@pytest.mark.parametrize("num_episodes, num_folds", [(20, 5), (7, 5), (3, 5), (6, 2)])
def test_cross_folds_test_every_episode_once_and_never_train_on_it(num_episodes, num_folds):
    from lerobot_casil.alignment.controller_em import _cross_folds

    folds = list(_cross_folds(num_episodes, num_folds))
    assert len(folds) == min(num_folds, num_episodes)
    tested = np.concatenate([test for _, test in folds])
    assert sorted(tested.tolist()) == list(range(num_episodes))
    for train, test in folds:
        assert not set(train) & set(test)
        assert len(train) + len(test) == num_episodes
    assert list(_cross_folds(1, num_folds)) == []


def test_neighbour_controllers_draw_neighbours_from_every_other_fold(monkeypatch):
    """Each frame's neighbours come from all the episodes outside its fold: with the episodes in twin pairs
    (0, 1), (2, 3), ..., a 1-nearest-neighbour controller predicts each frame exactly from its twin as long as
    the twin is in another fold, under five folds as under two halves (twins differ in parity)."""
    import lerobot_casil.alignment.controller_em as aligners

    rng = np.random.default_rng(0)
    inputs, actions = [], []
    for _ in range(5):
        x, a = rng.normal(size=(40, 3)), rng.normal(size=(40, 2))
        inputs += [x, x.copy()]
        actions += [a, a.copy()]
    starts = [np.array([0, 20])] * 10
    for num_folds in (2, 5):
        monkeypatch.setattr(aligners, "NEIGHBOUR_FOLDS", num_folds)
        model = aligners._NeighbourModel(inputs, actions, num_skills=2, neighbours=1, var_floor=0.05)
        assert model.held_out_error(starts) < 1e-12


def test_neighbour_refinement_stays_off_where_linear_controllers_predict_better(monkeypatch):
    import lerobot_casil.alignment.controller_em as aligners

    monkeypatch.setattr(aligners._NeighbourModel, "viterbi_em", lambda *a, **k: pytest.fail("refinement ran"))
    episodes, bounds = _object_episodes(0)  # linear controllers plus noise: the linear model is the right one
    starts, _ = controller_em_align(episodes, 2, action_dim=2)
    assert len(starts) == len(bounds)


def test_boundary_search_keeps_every_skill_above_the_length_floor():
    """The neighbour search's floor: an objective that always rewards shrinking skill 0 shrinks it to a blip
    without a floor, and to no less than `min_fraction` x the mean skill length with one."""
    from lerobot_casil.alignment.controller_em import _boundary_search

    class ShrinkSkillZero:  # the search's model interface; EM leaves a segmentation as it is
        num_skills = 4
        obs = [np.zeros((120, 1))] * 6

        def viterbi_em(self, starts, max_iters):
            return [st.copy() for st in starts], None

        def held_out_objective(self, starts):
            return -float(np.mean([st[1] for st in starts]))

    model = ShrinkSkillZero()
    equal = [uniform_starts(120, 4) for _ in model.obs]
    free, _ = _boundary_search(model, equal, None)
    floored, _ = _boundary_search(model, equal, None, min_fraction=1 / 3)
    assert np.mean([st[1] for st in free]) < 5
    assert 10 <= np.mean([st[1] for st in floored]) < 30


def test_a_registered_aligner_is_what_align_dataset_runs_and_names_cannot_clash(fetch_dataset, monkeypatch):
    """The Aligner interface is the only way align_dataset reaches an aligner: one registered here gets each
    task's episodes and skills, and its segmentation is the result; a second aligner under a taken name is
    refused."""
    from lerobot_casil.alignment import registry
    from lerobot_casil.alignment.uniform import uniform_align

    monkeypatch.setattr(registry, "ALIGNER_TYPES", dict(registry.ALIGNER_TYPES))
    seen = []

    @registry.register_aligner
    class LastFramesAligner(registry.SettinglessAligner):  # every skill but the first gets one frame at the end
        name = "test_last_frames"

        def align(self, task, skills):
            seen.append((list(task.episode_ids), list(skills)))
            k = len(skills)
            starts = [np.r_[0, np.arange(len(x) - k + 1, len(x))] for x in task.frames]
            return starts, uniform_align(task.frames, k)[1]

    meta, tasks = _meta(fetch_dataset)
    priors = {tasks[0]: ["A.", "B.", "C."]}
    result = align_dataset(fetch_dataset, meta.features, tasks, priors, aligner="test_last_frames", use_cache=False)
    assert seen == [(sorted(result.starts), ["A.", "B.", "C."])]
    assert all(s == [0, n - 2, n - 1] for s, n in ((result.starts[e], result.lengths[e]) for e in result.starts))
    with pytest.raises(ValueError, match="already registered"):

        @registry.register_aligner
        class Clash(registry.SettinglessAligner):
            name = "hmm"


def test_a_cut_short_cache_file_is_recomputed_and_rewritten(fetch_dataset, tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("CASIL_CACHE_DIR", str(tmp_path))
    meta, tasks = _meta(fetch_dataset)
    priors = {tasks[0]: ["A.", "B.", "C.", "D."]}
    first = align_dataset(fetch_dataset, meta.features, tasks, priors)
    (cached,) = tmp_path.glob("*.json")
    cached.write_text(cached.read_text()[:40])
    with caplog.at_level("WARNING"):
        again = align_dataset(fetch_dataset, meta.features, tasks, priors)
    assert "Ignoring unreadable alignment cache" in caplog.text
    assert again.starts == first.starts
    assert len(json.loads(cached.read_text())["episodes"]) == len(first.starts)  # rewritten whole


_ALIGN_INTO_SHARED_CACHE = """
import json, sys
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from lerobot_casil.alignment import align_dataset
root = sys.argv[1]
meta = LeRobotDatasetMetadata("local/x", root=root)
tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
print(json.dumps(align_dataset(root, meta.features, tasks, {tasks[0]: ["A.", "B.", "C.", "D."]}).starts))
"""


def test_two_trainings_sharing_one_cache_at_once(fetch_dataset, tmp_path):
    import os
    import subprocess
    import sys

    cache = tmp_path / "cache"
    env = {**os.environ, "CASIL_CACHE_DIR": str(cache), "HF_HUB_OFFLINE": "1"}
    runs = [subprocess.Popen([sys.executable, "-c", _ALIGN_INTO_SHARED_CACHE, str(fetch_dataset)], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outputs = [r.communicate(timeout=300) for r in runs]
    assert all(r.returncode == 0 for r in runs), [o[1][-2000:] for o in outputs]
    starts = [json.loads(o[0].strip().splitlines()[-1]) for o in outputs]
    assert starts[0] == starts[1]
    files = sorted(p.name for p in cache.iterdir())
    assert len(files) == 1 and files[0].endswith(".json"), files  # one valid file, no temporary left
    json.loads((cache / files[0]).read_text())
