"""Reliability: checkpoints load without pickle or remote code, and broken checkpoints fail clearly."""

import pickle

import numpy as np
import pytest
import torch
from support.policies import make_casil, rollout


@pytest.fixture(scope="module")
def saved(fetch_dataset, tmp_path_factory):
    from lerobot.policies.factory import make_pre_post_processors

    policy, meta = make_casil(fetch_dataset)
    path = tmp_path_factory.mktemp("ckpt") / "pretrained_model"
    policy.save_pretrained(path)
    for processor in make_pre_post_processors(policy.config, dataset_stats=meta.stats):
        processor.save_pretrained(path)
    expected, _ = rollout(policy, meta.stats, steps=10)
    return path, meta, expected


def test_checkpoint_is_safetensors_and_json_only_and_loads_without_pickle(saved, monkeypatch):
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    path, meta, expected = saved
    assert {p.suffix for p in path.iterdir()} <= {".json", ".safetensors"}, sorted(p.name for p in path.iterdir())
    (path / "pytorch_model.bin").write_bytes(b"not a pickle")  # a stray pickle file must never be read

    def refuse(*args, **kwargs):
        raise AssertionError("a checkpoint was unpickled")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, refuse)
    monkeypatch.setattr(torch, "load", refuse)
    try:
        policy = get_policy_class("casil").from_pretrained(path)
        make_pre_post_processors(policy.config, pretrained_path=str(path))
        actions, _ = rollout(policy, meta.stats, steps=10)
    finally:
        (path / "pytorch_model.bin").unlink()
    np.testing.assert_array_equal(actions, expected)


def test_truncated_safetensors_is_a_clear_error(saved, tmp_path):
    import shutil

    from lerobot.policies.factory import get_policy_class

    path, _, _ = saved
    broken = tmp_path / "broken"
    shutil.copytree(path, broken)
    data = (broken / "model.safetensors").read_bytes()
    (broken / "model.safetensors").write_bytes(data[: len(data) // 2])
    from lerobot_casil.policies.common.loading import CheckpointError

    with pytest.raises(CheckpointError, match="damaged or incomplete") as err:
        get_policy_class("casil").from_pretrained(broken)
    assert str(broken) in str(err.value) and "checkpoints/<step>/pretrained_model" in str(err.value)


@pytest.mark.parametrize("policy_type", ["casil", "bc", "hbc"])
def test_a_checkpoint_of_another_type_is_a_clear_error(saved, tmp_path, policy_type):
    """config.json says casil: the other classes refuse it with one line; an edited type is caught too."""
    import json
    import shutil

    from lerobot.policies.factory import get_policy_class

    from lerobot_casil.policies.common.loading import CheckpointError

    path, _, _ = saved
    edited = tmp_path / "edited"
    shutil.copytree(path, edited)
    config = json.loads((edited / "config.json").read_text())
    config["type"] = "bc" if policy_type == "casil" else "casil"
    (edited / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match=f"holds a {config['type']!r} checkpoint") as err:
        get_policy_class(policy_type).from_pretrained(edited)
    assert str(edited) in str(err.value) and "get_policy_class" in str(err.value)


def test_a_checkpoint_loaded_for_other_features_names_both(saved):
    """As lerobot-eval does for another env: the config's features come from the env, the weights do not fit."""
    from lerobot.configs import PreTrainedConfig
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.factory import get_policy_class

    from lerobot_casil.policies.common.loading import CheckpointError

    path, _, _ = saved
    config = PreTrainedConfig.from_pretrained(path)
    config.input_features = {**config.input_features, "observation.state": PolicyFeature(FeatureType.STATE, (18,))}
    with pytest.raises(CheckpointError, match="was trained on the features") as err:
        get_policy_class("casil").from_pretrained(path, config=config)
    message = str(err.value)
    assert "'observation.state': (10,)" in message and "'observation.state': (18,)" in message
