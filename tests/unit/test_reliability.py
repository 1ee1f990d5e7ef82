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
    with pytest.raises(Exception, match="(?i)safetensor|incomplete|header|invalid|deserializ") as err:
        get_policy_class("casil").from_pretrained(broken)
    assert not isinstance(err.value, AssertionError)
