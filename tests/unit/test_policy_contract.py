"""LeRobot's policy contract for the plugin's policy types: `predict_action_chunk` has no side effects (the
state of a rollout advances only in `select_action`)."""

import numpy as np
import pytest
import torch
from support.policies import make_any, rollout


def _rollout_with_extra_predictions(policy, stats, steps, extra_calls, seed=3):
    """`rollout`, but calling `predict_action_chunk` `extra_calls` times before every `select_action`."""
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_casil.bench.envs.fetch import FetchPickPlaceEnv

    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    env = FetchPickPlaceEnv(obs_type="state")
    obs, _ = env.reset(seed=seed)
    policy.reset()
    actions, predicted = [], []
    for _ in range(steps):
        batch = preprocess_observation({k: v[None] for k, v in obs.items()})
        batch["task"] = [env.task]
        batch = pre(batch)
        chunks = [policy.predict_action_chunk(batch) for _ in range(extra_calls)]
        action = policy.select_action(batch)
        predicted += [torch.equal(c[:, 0], action) for c in chunks]  # the chunk is the action select_action takes
        action = post(action)
        actions.append(action.numpy()[0])
        obs, *_ = env.step(action.numpy()[0])
    return np.array(actions), predicted


@pytest.mark.parametrize("policy_type", ["casil", "bc", "hbc"])
def test_predict_action_chunk_changes_nothing(policy_type, fetch_dataset):
    overrides = {"text_encoder": "hashing"} if policy_type == "casil" else {}
    policy, meta = make_any(policy_type, fetch_dataset, **overrides)
    policy.eval()
    plain, _ = rollout(policy, meta.stats, steps=40)
    probed, same = _rollout_with_extra_predictions(policy, meta.stats, steps=40, extra_calls=3)
    np.testing.assert_array_equal(plain, probed)
    assert all(same)


def test_predict_action_chunk_before_the_first_step_and_with_pending_commands(fetch_dataset):
    """Neither the first call of an episode (which builds the skill state) nor a pending skill command is
    consumed by predict_action_chunk."""
    policy, meta = make_any("casil", fetch_dataset, text_encoder="hashing")
    policy.eval()
    policy.reset()
    policy.set_skill_order([2, 0])
    commanded, _ = rollout(policy, meta.stats, steps=30, reset=False)
    policy.reset()
    policy.set_skill_order([2, 0])
    probed, same = _rollout_with_extra_predictions_keeping_commands(policy, meta.stats, steps=30)
    np.testing.assert_array_equal(commanded, probed)
    assert all(same)


def _rollout_with_extra_predictions_keeping_commands(policy, stats, steps):
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_casil.bench.envs.fetch import FetchPickPlaceEnv

    pre, post = make_pre_post_processors(policy.config, dataset_stats=stats)
    env = FetchPickPlaceEnv(obs_type="state")
    obs, _ = env.reset(seed=3)
    actions, same = [], []
    for step in range(steps):
        batch = preprocess_observation({k: v[None] for k, v in obs.items()})
        batch["task"] = [env.task]
        batch = pre(batch)
        if step == 0:
            assert policy._state is None  # nothing built yet
        chunk = policy.predict_action_chunk(batch)
        if step == 0:
            assert policy._state is None and policy._pending_commands  # still nothing, the command still pending
        action = policy.select_action(batch)
        same.append(torch.equal(chunk[:, 0], action))
        action = post(action)
        actions.append(action.numpy()[0])
        obs, *_ = env.step(action.numpy()[0])
    return np.array(actions), same


# ---------------------------------------------------------------- built from a config alone, as LeRobot's tooling does
TYPES = ["casil", "bc", "hbc"]


def _config(policy_type, cameras=("observation.images.laptop",), **fields):
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.factory import make_policy_config

    import lerobot_casil  # noqa: F401  (registers the types)

    cfg = make_policy_config(policy_type, device="cpu", push_to_hub=False, **fields)
    cfg.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (6,))}
    cfg.input_features.update({c: PolicyFeature(FeatureType.VISUAL, (3, 32, 32)) for c in cameras})
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (6,))}
    return cfg


def _observation(cameras=("observation.images.laptop",)):
    torch.manual_seed(0)
    obs = {"observation.state": torch.randn(1, 6), "task": ["Do the task."]}
    obs.update({c: torch.rand(1, 3, 32, 32) for c in cameras})
    return obs


@pytest.mark.parametrize("policy_type", TYPES)
def test_defaults_build_from_the_config_alone_and_act(policy_type):
    """LeRobot's test_policy_defaults: the class built from a config with features set and nothing else (no
    dataset, no tasks), here with two cameras; it then acts."""
    from lerobot.policies.factory import get_policy_class

    cameras = ("observation.images.front", "observation.images.wrist")
    policy = get_policy_class(policy_type)(_config(policy_type, cameras=cameras))
    assert policy.name == policy_type
    policy.eval()
    action = policy.select_action(_observation(cameras))
    assert action.shape == (1, 6) and torch.isfinite(action).all()


@pytest.mark.parametrize("policy_type", TYPES)
def test_save_and_load_round_trip_is_bit_exact(policy_type, tmp_path):
    """LeRobot's test_save_and_load_pretrained, and the same from config.json alone."""
    from lerobot.policies.factory import get_policy_class

    cls = get_policy_class(policy_type)
    cfg = _config(policy_type)
    policy = cls(cfg)
    policy.save_pretrained(tmp_path / "ckpt")
    for loaded in (cls.from_pretrained(tmp_path / "ckpt", config=cfg), cls.from_pretrained(tmp_path / "ckpt")):
        torch.testing.assert_close(list(policy.parameters()), list(loaded.parameters()), rtol=0, atol=0)
        for name, buf in policy.state_dict().items():
            assert torch.equal(buf, loaded.state_dict()[name]), name


@pytest.mark.parametrize("policy_type", TYPES)
def test_factory_by_name_and_optimizer(policy_type):
    """get_policy_class / make_policy_config / make_pre_post_processors by the type's name, and the optimizer
    LeRobot builds from the config's preset over get_optim_params()."""
    from lerobot.policies.factory import get_policy_class, make_policy_config, make_pre_post_processors

    import lerobot_casil  # noqa: F401

    cls = get_policy_class(policy_type)
    assert cls.name == policy_type and isinstance(make_policy_config(policy_type), cls.config_class)
    cfg = _config(policy_type)
    policy = cls(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=None)
    assert callable(pre) and callable(post)
    optimizer = cfg.get_optimizer_preset().build(policy.get_optim_params())
    trained = {id(p) for group in optimizer.param_groups for p in group["params"]}
    assert trained == {id(p) for p in policy.parameters() if p.requires_grad}


def test_casil_from_task_priors_in_the_config():
    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy

    priors = {"Stack the cups.": ["Grasp the red cup.", "Put it on the blue cup."]}
    policy = CasILPolicy(_config("casil", task_priors=priors, text_encoder="hashing"))
    assert policy.tasks == ["Stack the cups."] and policy.config.task_priors == priors
    assert policy.config.text_feature_dim > 0 and policy.option_text_emb.abs().sum(1).min() > 0
    policy.eval()
    obs = {**_observation(), "task": ["Stack the cups."]}
    policy.select_action(obs)
    policy.set_skill("Put it on the blue cup.")
    policy.select_action(obs)
    assert policy.current_skill == "Put it on the blue cup."


def test_casil_from_a_priors_folder_without_a_dataset(tmp_path):
    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy
    from lerobot_casil.priors import PriorFileError

    (tmp_path / "a.txt").write_text("# task: Open the door.\nTurn the handle.\nPull the door.\n")
    (tmp_path / "b.txt").write_text("# task: Close the door.\nPush the door.\n")
    policy = CasILPolicy(_config("casil", priors_path=str(tmp_path), text_encoder="hashing"))
    assert policy.config.task_priors == {"Open the door.": ["Turn the handle.", "Pull the door."],
                                         "Close the door.": ["Push the door."]}
    (tmp_path / "c.txt").write_text("Wave.\n")  # no header: no dataset task to match its name to
    with pytest.raises(PriorFileError, match="c.txt has no '# task: <task string>' header"):
        CasILPolicy(_config("casil", priors_path=str(tmp_path), text_encoder="hashing"))


def test_single_task_default_is_documented_and_runs_any_task():
    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy
    from lerobot_casil.policies.common.tasks import SINGLE_TASK

    policy = CasILPolicy(_config("casil", text_encoder="hashing"))
    assert policy.config.task_priors == {SINGLE_TASK: [SINGLE_TASK]}
    policy.eval()
    policy.select_action({**_observation(), "task": ["Something else."]})  # a single-task policy runs it anyway


@pytest.mark.parametrize("policy_type", TYPES)
def test_config_class_is_the_init_annotation(policy_type):
    """LeRobot's test_get_policy_and_config_classes: the config class is what `__init__`'s `config` annotation
    names (a string annotation, from `from __future__ import annotations`, would fail it)."""
    import inspect

    from lerobot.policies.factory import get_policy_class, make_policy_config

    import lerobot_casil  # noqa: F401  (registers the types, as LeRobot's CLIs do for installed plugins)

    cls = get_policy_class(policy_type)
    annotation = inspect.signature(cls.__init__).parameters["config"].annotation
    assert issubclass(make_policy_config(policy_type).__class__, annotation)
