"""Reliability: checkpoints load without pickle or remote code, and broken checkpoints fail clearly."""


import pytest
import torch


@pytest.mark.parametrize("policy_type", ["casil", "bc", "hbc"])
def test_same_seed_gives_the_same_loss_curve(policy_type, fetch_dataset):
    from support.policies import make_any, train_steps

    curves = []
    for _ in range(2):
        torch.manual_seed(0)  # parameter initialisation
        extra = {"text_encoder": "hashing"} if policy_type == "casil" else {}
        policy, meta = make_any(policy_type, fetch_dataset, **extra)
        curves.append([h["loss"] for h in train_steps(policy, meta, fetch_dataset, steps=12, seed=3)])
    assert curves[0] == curves[1]
    assert len(set(curves[0])) > 1  # it did train
