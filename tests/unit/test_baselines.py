"""The paper's baselines (BC, H-BC) in-process: learning, save/reload, H-BC's EM likelihood, naming."""

import itertools
import json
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
        tokens = policy._encode(batch, (b, w), policy.goal(batch, b, "cpu"))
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


def _one_step(task: str) -> dict:
    torch.manual_seed(1)
    return {"observation.state": torch.randn(2, 10), "observation.environment_state": torch.randn(2, 18),
            "task": [task, task]}


@pytest.mark.parametrize("kind", ["bc", "hbc"])
def test_baselines_read_the_goal_text_so_a_new_task_is_a_new_input(fetch_dataset, kind):
    """task_conditioning="text": the task string's embedding is the input; a task never trained on runs (it is
    embedded when it shows up) and is a different input from the training task."""
    policy, _ = make_any(kind, fetch_dataset, text_encoder="hashing", dropout=0.0)
    policy.eval()
    known = policy.config.tasks[0]
    assert torch.equal(policy.goal.text_vectors([known]), policy.goal.task_text_emb[:1])
    with torch.no_grad():  # a fresh H-BC's options barely depend on their input; sharpen its transitions
        for p in policy.parameters():
            p.mul_(3.0)
    a_known = policy.predict_action_chunk(_one_step(known))
    unseen = "Carry the block to the far corner, then let go."
    a_new = policy.predict_action_chunk(_one_step(unseen))
    assert not torch.allclose(a_known, a_new, atol=1e-4)
    assert torch.equal(policy.predict_action_chunk(_one_step(known)), a_known)  # nothing was changed by it
    assert unseen in policy.goal._unseen and unseen not in policy.state_dict().__repr__()


def test_learned_task_table_knows_only_its_training_tasks(fetch_dataset):
    policy, _ = make_any("bc", fetch_dataset, task_conditioning="embedding")
    policy.eval()
    single = policy.predict_action_chunk(_one_step("Some other name for the same task."))  # one task: runs it
    assert torch.equal(single, policy.predict_action_chunk(_one_step(policy.config.tasks[0])))
    policy.goal._task_ids.tasks = [policy.config.tasks[0], "Another task."]
    with pytest.raises(ValueError, match="knows the tasks"):
        policy.predict_action_chunk(_one_step("Unknown."))


@pytest.mark.parametrize("kind", ["bc", "hbc"])
def test_a_checkpoint_from_before_the_goal_text_input_loads_with_its_task_table(fetch_dataset, tmp_path, kind):
    """Checkpoints written before `task_conditioning` existed (no such field, the table saved as `task_emb`)
    load as the learned table and give the same actions."""
    from lerobot.policies.factory import get_policy_class
    from safetensors.torch import load_file, save_file

    policy, _ = make_any(kind, fetch_dataset, task_conditioning="embedding", dropout=0.0)
    policy.eval()
    policy.save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    for key in ("task_conditioning", "text_encoder", "text_feature_dim"):
        del config[key]
    (tmp_path / "config.json").write_text(json.dumps(config))
    weights = load_file(tmp_path / "model.safetensors")
    weights["task_emb.weight"] = weights.pop("goal.table.weight")
    save_file(weights, tmp_path / "model.safetensors")

    loaded = get_policy_class(kind).from_pretrained(tmp_path)
    loaded.eval()
    assert loaded.config.task_conditioning == "embedding"
    batch = _one_step(policy.config.tasks[0])
    assert torch.equal(loaded.predict_action_chunk(batch), policy.predict_action_chunk(batch))


def test_invalid_task_conditioning_is_refused():
    from lerobot_casil.policies.bc.configuration_bc import BCConfig

    with pytest.raises(ValueError, match="task_conditioning"):
        BCConfig(task_conditioning="one-hot")
