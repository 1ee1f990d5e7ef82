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
