"""controller_em on real maze demos: the nearest-neighbour refinement, its subset search and its switch (slow: maze alignments)."""

import json

import numpy as np
import pytest

from lerobot_casil.alignment import align_dataset, starts_to_labels
from lerobot_casil.alignment.controller_em import controller_em_align


def _meta(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata("local/casil_fetch", root=root)
    tasks = {int(r.task_index): t for t, r in meta.tasks.iterrows()}
    return meta, tasks


def _maze_alignment_case(root):
    from lerobot_casil.alignment import load_episode_arrays
    from lerobot_casil.alignment.scoring import true_starts

    meta, _ = _meta(root)
    eps = load_episode_arrays(root, meta.features)
    phases = json.loads((root / "expert_phases.json").read_text())
    frames = [eps[e]["frames"] for e in sorted(eps)]
    truth = [true_starts(phases[str(e)], 4) for e in sorted(eps)]
    kwargs = dict(action_dim=eps[0]["action_dim"], event_columns=eps[0]["env_columns"])

    def accuracy(starts, episodes=None):
        episodes = range(len(frames)) if episodes is None else episodes
        right = []
        for i in episodes:
            right.append(starts_to_labels(starts[i], len(frames[i])) == starts_to_labels(truth[i], len(frames[i])))
        return np.mean(np.concatenate(right))

    return frames, kwargs, accuracy


@pytest.fixture(scope="module")
def linear_starts(maze_dataset):
    """controller_em's segmentation with linear controllers only (no refinement), computed once."""
    frames, kwargs, _ = _maze_alignment_case(maze_dataset)
    return controller_em_align(frames, 4, neighbours=0, **kwargs)[0]


def test_neighbour_refinement_finds_the_maze_legs(maze_dataset, linear_starts):
    """On maze the legs' forces are saturated steering towards the next cell, which no smooth controller
    fits; EM with linear controllers stays near equal segments, the nearest-neighbour refinement does not."""
    frames, kwargs, accuracy = _maze_alignment_case(maze_dataset)
    refined, _ = controller_em_align(frames, 4, **kwargs)
    assert accuracy(refined) > 0.9
    assert accuracy(refined) > accuracy(linear_starts) + 0.04


def test_neighbour_search_on_a_subset_segments_the_other_episodes_as_well(maze_dataset, monkeypatch):
    """Above MAX_SEARCH_EPISODES the search runs on an evenly spread subset and the other episodes are segmented
    with controllers fitted on it: they come out about as right as the searched ones."""
    import lerobot_casil.alignment.controller_em as aligners

    monkeypatch.setattr(aligners, "MAX_SEARCH_EPISODES", 8)
    frames, kwargs, accuracy = _maze_alignment_case(maze_dataset)
    starts, _ = controller_em_align(frames, 4, **kwargs)
    searched = np.unique(np.linspace(0, len(frames) - 1, 8).round().astype(int))
    others = np.setdiff1d(np.arange(len(frames)), searched)
    assert len(others) == len(frames) - 8
    assert accuracy(starts, others) > accuracy(starts, searched) - 0.05
    assert accuracy(starts, others) > 0.8


def test_align_dataset_neighbours_zero_turns_the_refinement_off(maze_dataset, linear_starts):
    """`neighbours=0` (the policy's `alignment_neighbours`, casil-annotate's `--neighbours`) gives the linear
    controllers' segmentation, and is part of the cache key, so a cached refined alignment is not reused."""
    from lerobot_casil.alignment import load_episode_arrays
    from lerobot_casil.alignment.cache import cache_key

    meta, tasks = _meta(maze_dataset)
    priors = {tasks[0]: ["A.", "B.", "C.", "D."]}
    result = align_dataset(maze_dataset, meta.features, tasks, priors, "controller_em", use_cache=False, neighbours=0)
    assert [result.starts[e] for e in sorted(result.starts)] == [list(s) for s in linear_starts]
    data = load_episode_arrays(maze_dataset, meta.features)
    keys = {cache_key(data, tasks, priors, {"aligner": "controller_em", "neighbours": k}) for k in (0, 5)}
    assert len(keys) == 2
    with pytest.raises(ValueError, match="neighbours must be >= 0"):
        align_dataset(maze_dataset, meta.features, tasks, priors, use_cache=False, neighbours=-1)
