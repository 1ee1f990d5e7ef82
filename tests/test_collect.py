import json

import numpy as np
import pytest

from lerobot_casil.collect import PHASES_FILENAME, collect
from lerobot_casil.envs.fetch import FETCH_PRIORS, FETCH_TASK
from lerobot_casil.priors import DATASET_PRIORS_DIRNAME, load_task_priors


@pytest.fixture(scope="module")
def two_episodes(tmp_path_factory):
    root = tmp_path_factory.mktemp("collect") / "fetch2"
    summary = collect("fetch", 2, root, "local/fetch2", seed=5, progress=False)
    return root, summary


def test_collected_dataset_loads_with_features_task_priors_and_phases(two_episodes):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, summary = two_episodes
    ds = LeRobotDataset("local/fetch2", root=root)
    assert ds.num_episodes == 2
    for key, shape in [("observation.state", (10,)), ("observation.environment_state", (18,)), ("action", (4,))]:
        assert tuple(ds.meta.features[key]["shape"]) == shape
    assert ds[0]["task"] == FETCH_TASK
    assert load_task_priors(root / DATASET_PRIORS_DIRNAME, [FETCH_TASK]) == {FETCH_TASK: FETCH_PRIORS}
    phases = json.loads((root / PHASES_FILENAME).read_text())
    lengths = [int(x) for x in ds.meta.episodes["length"]]
    assert [len(phases[str(i)]) for i in range(2)] == lengths
    for i in range(2):
        p = np.array(phases[str(i)])
        assert p[0] == 0 and np.all(np.diff(p) >= 0) and p[-1] == 3  # all four phases, in order
    assert summary["rejection_rate"] < 0.5


def test_same_arguments_give_the_same_data(two_episodes, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, _ = two_episodes
    collect("fetch", 2, tmp_path / "again", "local/fetch2", seed=5, progress=False)
    a = LeRobotDataset("local/fetch2", root=root)
    b = LeRobotDataset("local/fetch2", root=tmp_path / "again")
    assert len(a) == len(b)
    assert np.array_equal(
        np.stack([a[i]["action"].numpy() for i in range(len(a))]),
        np.stack([b[i]["action"].numpy() for i in range(len(b))]),
    )


def test_collect_refuses_a_non_empty_folder(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "file").write_text("keep me")
    with pytest.raises(FileExistsError, match="not empty"):
        collect("fetch", 1, tmp_path / "x", "local/x", progress=False)
    assert (tmp_path / "x" / "file").read_text() == "keep me"


def test_failed_collection_leaves_nothing(tmp_path, monkeypatch):
    import lerobot_casil.collect as mod

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(mod, "rollout_expert", boom)
    with pytest.raises(KeyboardInterrupt):
        collect("fetch", 1, tmp_path / "ds", "local/x", progress=False)
    assert not (tmp_path / "ds").exists()
    assert list(tmp_path.iterdir()) == []


def test_env_passes_gymnasium_checker():
    from gymnasium.utils.env_checker import check_env

    from lerobot_casil.envs.fetch import FetchPickPlaceEnv

    check_env(FetchPickPlaceEnv(), skip_render_check=True)
