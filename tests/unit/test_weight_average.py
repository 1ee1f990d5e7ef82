"""Weight averaging (`ema_decay`): the average follows the documented rule, eval mode acts with it and train mode
with the trained weights, checkpoints keep both in one layout whatever the mode, and a reload acts the same."""

import json
import logging

import pytest
import torch
from safetensors.torch import load_file
from support.policies import assert_reload_gives_identical_actions, make_any, train_steps
from torch import nn

from lerobot_casil.policies.common.weight_average import WeightAverage


def _params(policy) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in policy.named_parameters()}


def _equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_the_average_follows_the_documented_rule():
    """avg_0 = theta_0, then avg_t = d_t * avg_(t-1) + (1 - d_t) * theta_t with d_t = min(decay, t / (10 + t))."""
    layer = nn.Linear(3, 2)
    average = WeightAverage(layer, decay=0.9)
    torch.manual_seed(0)
    expected = None
    for t in range(40):
        with torch.no_grad():
            layer.weight.copy_(torch.randn(2, 3))
        d = min(0.9, t / (10 + t))
        expected = layer.weight.detach().clone() if expected is None else d * expected + (1 - d) * layer.weight
        average.update(layer)
    assert int(average.updates) == 40
    assert torch.allclose(average.weight, expected, atol=1e-6)
    assert not torch.allclose(average.weight, layer.weight)  # an average, not the last iterate


def test_the_average_sits_nearer_the_optimum_than_the_noisy_last_iterate():
    """What it is for: with minibatch noise at a constant rate the last iterate jitters around the optimum;
    the average of the recent iterates is nearer to it."""
    torch.manual_seed(0)
    model = nn.Linear(8, 1, bias=False)
    optimum = torch.randn(1, 8)
    average = WeightAverage(model, decay=0.98)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    last, averaged = [], []
    for step in range(600):
        x = torch.randn(16, 8)
        loss = ((model(x) - x @ optimum.T - 0.5 * torch.randn(16, 1)) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        average.update(model)
        if step >= 300:
            last.append((model.weight - optimum).norm().item())
            averaged.append((average.weight - optimum).norm().item())
    assert sum(averaged) < 0.5 * sum(last)


@pytest.mark.parametrize("policy_type", ["casil", "bc", "hbc"])
def test_eval_mode_acts_with_the_average_and_train_mode_with_the_trained_weights(policy_type, fetch_dataset,
                                                                                  tmp_path, caplog):
    extra = {"text_encoder": "hashing"}
    policy, meta = make_any(policy_type, fetch_dataset, ema_decay=0.9, **extra)
    train_steps(policy, meta, fetch_dataset, steps=12)  # ends in eval mode
    policy.train()
    trained = _params(policy)
    average = {k: getattr(policy.weight_average, k.replace(".", "__")).clone() for k in trained}
    assert int(policy.weight_average.updates) == 12
    assert not _equal(trained, average)

    policy.eval()
    assert _equal(_params(policy), average)
    policy.eval()  # idempotent
    assert _equal(_params(policy), average)
    with pytest.raises(RuntimeError, match="call policy.train"):
        policy.update()  # an optimizer step on the averaged weights would corrupt both sets

    # Saved in eval mode, the file still holds the trained weights under the parameters' names.
    policy.save_pretrained(tmp_path / "ckpt")
    saved = load_file(tmp_path / "ckpt" / "model.safetensors")
    assert all(torch.equal(saved[k], trained[k]) for k in trained)
    assert all(torch.equal(saved["weight_average." + k.replace(".", "__")], average[k]) for k in trained)
    assert _equal(_params(policy), average)  # and the policy still acts with the average

    # state_dict() has that layout in either mode, so a round trip through it changes nothing.
    state = {k: v.clone() for k, v in policy.state_dict().items()}
    assert all(torch.equal(state[k], saved[k]) for k in saved)
    policy.load_state_dict(state)
    assert _equal(_params(policy), average)

    policy.train()
    assert _equal(_params(policy), trained)

    cls = type(policy)
    reloaded = cls.from_pretrained(tmp_path / "ckpt")  # LeRobot leaves it in eval mode
    assert _equal(_params(reloaded), average)
    reloaded.train()  # lerobot-train --resume: the trained weights and the update count come back
    assert _equal(_params(reloaded), trained) and int(reloaded.weight_average.updates) == 12

    with caplog.at_level(logging.WARNING):
        plain = cls.from_pretrained(tmp_path / "ckpt", config=_with(reloaded.config, ema_decay=0.0))
    assert plain.weight_average is None and _equal(_params(plain), trained)
    assert not [r for r in caplog.records if "key" in r.getMessage().lower()]  # the unused average is no mismatch


def _with(config, **fields):
    import copy

    config = copy.deepcopy(config)
    for k, v in fields.items():
        setattr(config, k, v)
    return config


def test_a_checkpoint_trained_without_averaging_acts_with_its_trained_weights(fetch_dataset, tmp_path):
    """No update has been made: there is no average to act with (not the weights the policy was built with)."""
    policy, meta = make_any("bc", fetch_dataset, text_encoder="hashing", ema_decay=0.0)
    train_steps(policy, meta, fetch_dataset, steps=3)
    policy.save_pretrained(tmp_path / "ckpt")
    loaded = type(policy).from_pretrained(tmp_path / "ckpt", config=_with(policy.config, ema_decay=0.99))
    assert loaded.weight_average is not None and not loaded.training
    policy.train()
    assert _equal(_params(loaded), _params(policy))


@pytest.mark.parametrize("policy_type", ["casil", "bc", "hbc"])
def test_a_checkpoint_from_before_ema_decay_loads_without_an_average(policy_type, fetch_dataset, tmp_path):
    """Its config.json lacks the field: it was trained without an average, so it loads with averaging off
    (rather than the default, which would warn of the average's keys as missing and average on --resume)."""
    policy, meta = make_any(policy_type, fetch_dataset, text_encoder="hashing", ema_decay=0.0)
    train_steps(policy, meta, fetch_dataset, steps=2)
    policy.save_pretrained(tmp_path / "ckpt")
    config_file = tmp_path / "ckpt" / "config.json"
    saved = json.loads(config_file.read_text())
    del saved["ema_decay"]
    config_file.write_text(json.dumps(saved))
    loaded = type(policy).from_pretrained(tmp_path / "ckpt")
    assert loaded.config.ema_decay == 0.0 and loaded.weight_average is None
    policy.eval()
    assert _equal(_params(loaded), _params(policy))


def test_an_averaged_casil_reloads_with_identical_actions_and_learns_new_tasks(fetch_dataset, tmp_path):
    policy, meta = make_any("casil", fetch_dataset, ema_decay=0.9, text_encoder="hashing")
    train_steps(policy, meta, fetch_dataset, steps=12)
    assert_reload_gives_identical_actions(policy, meta.stats, tmp_path)

    # A new task with an unseen skill grows the option table in eval mode (the average in): the trained rows
    # come back in train mode, the average keeps its own, the new row is zero in both.
    policy.train()
    trained_rows = policy.option_id_emb.weight.detach().clone()
    policy.eval()
    averaged_rows = policy.option_id_emb.weight.detach().clone()
    policy.add_tasks({"Wave.": ["Raise the arm.", "Wave it."]})
    grown = policy.option_id_emb.weight.shape[0]
    assert grown == trained_rows.shape[0] + 2
    assert torch.equal(policy.option_id_emb.weight[: len(averaged_rows)], averaged_rows)
    policy.train()
    assert torch.equal(policy.option_id_emb.weight[: len(trained_rows)], trained_rows)
    assert not policy.option_id_emb.weight[len(trained_rows):].any()


def test_training_on_from_a_checkpoint_adopts_the_weights_it_acts_with(fetch_dataset, tmp_path):
    """Option-GAIL's online updates start from an H-BC checkpoint: they must train, and save, the averaged
    weights that checkpoint acts with, not the trained ones hidden behind them."""
    policy, meta = make_any("hbc", fetch_dataset, ema_decay=0.9, text_encoder="hashing")
    train_steps(policy, meta, fetch_dataset, steps=12)
    policy.eval()
    acting = _params(policy)
    policy.train()
    assert not _equal(_params(policy), acting)

    policy.adopt_acting_weights()
    assert policy.weight_average is None and policy.config.ema_decay == 0.0
    policy.train()
    assert _equal(_params(policy), acting)
    policy.save_pretrained(tmp_path / "ckpt")
    saved = load_file(tmp_path / "ckpt" / "model.safetensors")
    assert not any(k.startswith("weight_average.") for k in saved)
    assert all(torch.equal(saved[k], acting[k]) for k in acting)
