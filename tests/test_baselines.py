"""The paper's baselines (BC, H-BC) in-process: learning, save/reload, H-BC's EM likelihood, naming."""

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from conftest import assert_reload_gives_identical_actions, make_any, make_casil, rollout, train_steps

from lerobot_casil.priors import PriorFileError


@pytest.fixture(scope="module")
def trained_bc(fetch_dataset):
    policy, meta = make_any("bc", fetch_dataset)
    return policy, meta, train_steps(policy, meta, fetch_dataset, steps=80)


@pytest.fixture(scope="module")
def trained_hbc(fetch_dataset):
    policy, meta = make_any("hbc", fetch_dataset)
    return policy, meta, train_steps(policy, meta, fetch_dataset, steps=80)


def _mean(history, key, sl):
    return float(np.mean([h[key] for h in history[sl]]))


def test_bc_loss_falls(trained_bc):
    _, _, history = trained_bc
    assert _mean(history, "loss", slice(-10, None)) < 0.3 * _mean(history, "loss", slice(0, 10))


def test_hbc_marginal_likelihood_rises_and_actions_fit(trained_hbc):
    _, _, history = trained_hbc
    assert _mean(history, "nll_per_step", slice(-10, None)) < _mean(history, "nll_per_step", slice(0, 10)) - 1.0
    assert _mean(history, "action_mse", slice(-10, None)) < 0.3 * _mean(history, "action_mse", slice(0, 10))


def test_hbc_takes_k_from_the_priors_without_reading_their_texts(trained_hbc, fetch_dataset, tmp_path):
    policy, _, _ = trained_hbc
    assert policy.config.num_options == 4  # the Fetch prior file has four skills
    assert policy.transition.option_in.num_embeddings == 5  # K options plus "start"
    assert not hasattr(policy.config, "task_priors")  # the texts are not kept
    with pytest.raises(PriorFileError):
        make_any("hbc", fetch_dataset, priors_path=str(tmp_path))  # no prior file there
    explicit, _ = make_any("hbc", fetch_dataset, priors_path=str(tmp_path), num_options=3)  # priors not needed
    assert explicit.config.num_options == 3


@pytest.mark.parametrize("trained", ["trained_bc", "trained_hbc"])
def test_reload_in_a_fresh_process_gives_identical_actions(trained, request, tmp_path):
    policy, meta, _ = request.getfixturevalue(trained)
    assert_reload_gives_identical_actions(policy, meta.stats, tmp_path)


def test_hbc_infers_its_option_online_and_reset_forgets_it(trained_hbc):
    policy, meta, _ = trained_hbc
    actions, options = rollout(policy, meta.stats, steps=30, probe=lambda p: p.current_options()[0])
    assert np.all(np.isfinite(actions))
    assert all(0 <= o < policy.config.num_options for o in options)
    policy.reset()
    assert policy.current_options() == []


def test_hbc_likelihood_equals_the_sum_over_all_option_sequences(fetch_dataset):
    """The forward recursion must equal brute-force marginalisation over every option sequence."""
    policy, _ = make_any("hbc", fetch_dataset, num_options=2, history_length=3, dropout=0.0)
    policy.eval()
    k, w, b = 2, 3, 2
    torch.manual_seed(0)
    with torch.no_grad():  # sharpen the fresh transition policy, so a wrong start belief changes the result
        policy.transition.option_in.weight.normal_(0.0, 3.0)
        policy.transition.rest[-1].weight.mul_(20.0)
    batch = {
        "observation.state": torch.randn(b, w, 10),
        "observation.environment_state": torch.randn(b, w, 18),
        "action": torch.randn(b, w, 4),
        # sample 0 starts mid-episode; sample 1's first slot is padding (the window reaches before frame 0)
        "action_is_pad": torch.tensor([[False, False, False], [True, False, False]]),
        "task": [policy.config.tasks[0]] * b,
    }
    loss, _ = policy.forward(batch)

    with torch.no_grad():
        tokens = policy._encode(batch, (b, w), torch.zeros(b, dtype=torch.long))
        log_trans = policy._transition_logp(tokens)  # (B, W, K+1, K)
        log_act, _ = policy._action_logp(tokens, batch["action"])  # (B, W, K)
    total = 0.0
    for i in range(b):
        steps = [t for t in range(w) if not batch["action_is_pad"][i, t]]
        starts = [k] if batch["action_is_pad"][i, 0] else list(range(k))
        terms = []
        for c0 in starts:
            prior = 0.0 if c0 == k else -math.log(k)
            for seq in itertools.product(range(k), repeat=len(steps)):
                lp, prev = prior, c0
                for t, c in zip(steps, seq, strict=True):
                    lp += float(log_trans[i, t, prev, c] + log_act[i, t, c])
                    prev = c
                terms.append(lp)
        total += float(torch.logsumexp(torch.tensor(terms, dtype=torch.float64), 0))
    n_valid = int((~batch["action_is_pad"]).sum())
    assert float(loss) == pytest.approx(-total / n_valid, rel=1e-4)


def test_hbc_detects_windows_that_begin_at_the_episode_start(trained_hbc):
    policy, meta, _ = trained_hbc
    w = policy.config.history_length
    start = int(meta.episodes["dataset_from_index"][1])
    batch = {
        "index": torch.tensor([start + w - 1, start + w]),
        "episode_index": torch.tensor([1, 1]),
    }
    no_padding = torch.ones(2, w, dtype=torch.bool)
    assert policy._window_starts_episode(batch, no_padding).tolist() == [True, False]


def test_baselines_have_casil_sized_parameter_counts(fetch_dataset):
    casil, _ = make_casil(fetch_dataset, text_encoder="sentence-transformers/all-MiniLM-L6-v2")
    counts = {"casil": sum(p.numel() for p in casil.parameters())}
    for kind in ("bc", "hbc"):
        policy, _ = make_any(kind, fetch_dataset)
        counts[kind] = sum(p.numel() for p in policy.parameters())
    for kind in ("bc", "hbc"):
        assert 0.5 < counts[kind] / counts["casil"] < 1.5, counts


def test_a_policy_type_name_taken_by_another_package_is_refused():
    from lerobot.configs import PreTrainedConfig

    from lerobot_casil.policies.common.config import CommonPolicyConfig
    from lerobot_casil.policies.common.registry import PolicyNameCollisionError, register_policy_type

    @dataclass
    class ACTConfig(CommonPolicyConfig):  # same name as LeRobot's, other module
        pass

    with pytest.raises(PolicyNameCollisionError, match="'act' is already registered by lerobot"):
        register_policy_type("act")(ACTConfig)
    assert PreTrainedConfig.get_choice_class("act").__module__.startswith("lerobot.")  # not shadowed
    from lerobot_casil.policies.bc.configuration_bc import BCConfig

    assert register_policy_type("bc")(BCConfig) is BCConfig  # re-registering the same class is harmless


def test_new_baseline_without_dataset_is_a_clear_error():
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_casil.policies.bc.configuration_bc import BCConfig
    from lerobot_casil.policies.bc.modeling_bc import BCPolicy
    from lerobot_casil.policies.hbc.configuration_hbc import HBCConfig
    from lerobot_casil.policies.hbc.modeling_hbc import HBCPolicy

    for config_cls, policy_cls in ((BCConfig, BCPolicy), (HBCConfig, HBCPolicy)):
        cfg = config_cls(device="cpu")
        cfg.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (3,))}
        cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
        with pytest.raises(ValueError, match="needs its training dataset"):
            policy_cls(cfg)


def test_invalid_hbc_settings_are_refused():
    from lerobot_casil.policies.hbc.configuration_hbc import HBCConfig

    with pytest.raises(ValueError, match="num_options"):
        HBCConfig(num_options=-1)
    with pytest.raises(ValueError, match="min_log_std"):
        HBCConfig(min_log_std=1.0, max_log_std=0.0)
