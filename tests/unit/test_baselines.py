"""The paper's baselines (BC, H-BC) in-process: learning, save/reload, H-BC's EM likelihood, naming."""

import itertools
import math
from dataclasses import dataclass

import pytest
import torch
from support.policies import make_any, make_casil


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


def test_new_baseline_without_dataset_uses_the_config_or_a_single_task():
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_casil.policies.bc.configuration_bc import BCConfig
    from lerobot_casil.policies.bc.modeling_bc import BCPolicy
    from lerobot_casil.policies.common.tasks import SINGLE_TASK
    from lerobot_casil.policies.hbc.configuration_hbc import HBCConfig
    from lerobot_casil.policies.hbc.modeling_hbc import HBCPolicy

    for config_cls, policy_cls in ((BCConfig, BCPolicy), (HBCConfig, HBCPolicy)):
        cfg = config_cls(device="cpu")
        cfg.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (3,))}
        cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
        assert policy_cls(cfg).config.tasks == [SINGLE_TASK]
    cfg = HBCConfig(device="cpu", tasks=["Open.", "Close."], num_options=3)
    cfg.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (3,))}
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
    policy = HBCPolicy(cfg)
    assert policy.config.tasks == ["Open.", "Close."] and policy.log_std.shape == (3, 2)


def test_invalid_hbc_settings_are_refused():
    from lerobot_casil.policies.hbc.configuration_hbc import HBCConfig

    with pytest.raises(ValueError, match="num_options"):
        HBCConfig(num_options=-1)
    with pytest.raises(ValueError, match="min_log_std"):
        HBCConfig(min_log_std=1.0, max_log_std=0.0)
