"""History windows from memory (`history_from_memory`, the default) give exactly the batches LeRobot's
`delta_timestamps` loading gives, so training is unchanged, only faster."""

import dataclasses

import pytest
import torch
from support.policies import make_any, make_casil, train_steps

from lerobot_casil.policies.common.history import history_keys


@pytest.fixture(scope="module")
def camera_dataset(tmp_path_factory):
    """3 Fetch episodes with a 32x32 camera beside the state: episode boundaries, and windows padded at starts."""
    from lerobot_casil.bench.collect import collect

    root = tmp_path_factory.mktemp("data") / "fetch_camera"
    collect("fetch", 3, root, "local/casil_fetch", images=True, image_size=32, progress=False)
    return root


def _batches(policy, meta, root, indices):
    """(LeRobot's windows, the in-memory windows) of the same frames, both through the policy's preprocessor."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    slow_config = dataclasses.replace(policy.config, history_from_memory=False)
    windows = LeRobotDataset("local/casil_fetch", root=root, delta_timestamps=resolve_delta_timestamps(slow_config, meta))
    frames = LeRobotDataset("local/casil_fetch", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    collate = torch.utils.data.default_collate
    slow = pre(collate([windows[i] for i in indices]))
    fast = policy._frames.with_history(pre(collate([frames[i] for i in indices])))
    return slow, fast


@pytest.mark.parametrize("policy_type", ["casil", "bc", "hbc"])
def test_in_memory_windows_equal_lerobots_windows(policy_type, camera_dataset):
    extra = {"text_encoder": "hashing"} if policy_type == "casil" else {}
    policy, meta = make_any(policy_type, camera_dataset, **extra)
    assert policy.config.observation_delta_indices is None  # LeRobot loads the current frame only
    starts = [int(s) for s in meta.episodes["dataset_from_index"]]
    indices = [0, 1, 3, starts[1], starts[1] + 2, starts[2] + 20, meta.total_frames - 1]
    slow, fast = _batches(policy, meta, camera_dataset, indices)
    keys = history_keys(policy.config)
    assert "observation.image" in keys and "observation.state" in keys and "action" in keys
    w = policy.config.history_length
    for key in keys:
        assert fast[key].shape == slow[key].shape and fast[key].shape[1] == w, key
        assert torch.equal(fast[key], slow[key]), (key, (fast[key] - slow[key]).abs().max())
        assert torch.equal(fast[f"{key}_is_pad"], slow[f"{key}_is_pad"]), key
    assert fast["action_is_pad"][0].sum() == w - 1 and not fast["action_is_pad"][-1].any()


def test_training_from_memory_gives_the_same_losses(fetch_dataset):
    """Same seed, same sample order: the losses of 6 CasIL steps are identical either way."""
    fast, meta = make_casil(fetch_dataset)
    slow, _ = make_casil(fetch_dataset, history_from_memory=False)
    assert slow.config.observation_delta_indices is not None
    losses = [[h["loss"] for h in train_steps(p, meta, fetch_dataset, steps=6, batch_size=16)] for p in (fast, slow)]
    assert losses[0] == losses[1]


def test_a_dataset_over_the_memory_limit_is_a_clear_error(fetch_dataset):
    from lerobot_casil.policies.common.history import DatasetTooLargeForMemory

    with pytest.raises(DatasetTooLargeForMemory, match="history_from_memory=false"):
        make_any("bc", fetch_dataset, history_memory_limit_gb=1e-9)
