"""CasIL policy behaviour, in-process: learning, inference state, save/reload, documented errors."""


import numpy as np
import pytest
import torch
from conftest import assert_reload_gives_identical_actions, make_casil, rollout, train_steps

from lerobot_casil.alignment import AlignmentError
from lerobot_casil.priors import PriorFileError


@pytest.fixture(scope="module")
def trained(fetch_dataset):
    policy, meta = make_casil(fetch_dataset)
    history = train_steps(policy, meta, fetch_dataset, steps=150)
    return policy, meta, history


def test_loss_falls_and_cognition_beats_chance(trained):
    _, _, history = trained
    first = np.mean([h["loss"] for h in history[:10]])
    last = np.mean([h["loss"] for h in history[-10:]])
    assert last < 0.5 * first
    k = 4
    accuracy = np.mean([h["cognition_acc"] for h in history[-10:]])
    assert accuracy > 2.0 / k, accuracy  # chance is 1/K


def test_priors_and_text_embeddings_are_stored_in_the_config_and_weights(trained):
    policy, _, _ = trained
    assert list(policy.config.task_priors.values())[0][0] == "Move the gripper above the block."
    assert policy.config.text_feature_dim == policy.option_text_emb.shape[1]
    assert torch.count_nonzero(policy.option_text_emb) > 0
    assert "option_text_emb" in policy.state_dict() and "goal_text_emb" in policy.state_dict()
    assert not any(k.startswith("_frame_") for k in policy.state_dict())  # alignment tables are not saved


def test_without_cognition_loss_is_reported_not_optimized(fetch_dataset):
    policy, meta = make_casil(fetch_dataset, cognition_weight=0.0)
    history = train_steps(policy, meta, fetch_dataset, steps=40)
    assert history[-1]["loss"] < history[0]["loss"]
    for h in history:
        assert "cognition_loss" in h and "cognition_acc" in h
        expected = h["action_loss"] + policy.config.termination_weight * (h["remaining_loss"] + h["duration_loss"])
        assert h["loss"] == pytest.approx(expected, rel=1e-5)


def _rollout(policy, meta, steps=25, seed=3, obs_type="state"):
    """Actions and active skill texts of a Fetch rollout."""
    return rollout(policy, meta.stats, steps, seed, obs_type, probe=lambda p: p.current_skill)


def test_select_action_walks_the_skill_chain_in_order(trained):
    policy, meta, _ = trained
    _, skills = _rollout(policy, meta, steps=40)
    order = list(dict.fromkeys(skills))
    priors = policy.config.task_priors[policy.tasks[0]]
    assert order == priors[: len(order)] and len(order) >= 2
    policy.reset()
    assert policy.current_skill is None


def test_save_and_reload_in_a_fresh_process_gives_identical_actions(trained, tmp_path):
    policy, meta, _ = trained
    assert_reload_gives_identical_actions(policy, meta.stats, tmp_path)


def test_missing_prior_file_is_a_clear_error(fetch_dataset, tmp_path):
    with pytest.raises(PriorFileError, match="pick_up_the_block_and_place_it_at_the_target.txt"):
        make_casil(fetch_dataset, priors_path=str(tmp_path))  # an empty folder has no *.txt
    (tmp_path / "x.txt").write_text("# task: some other task\nA.\n")
    with pytest.raises(PriorFileError, match="No cognition-prior file for dataset task"):
        make_casil(fetch_dataset, priors_path=str(tmp_path))


def test_empty_prior_file_is_a_clear_error(fetch_dataset, tmp_path):
    f = tmp_path / "empty.txt"
    f.write_text("# nothing here\n")
    with pytest.raises(PriorFileError, match="has no skills"):
        make_casil(fetch_dataset, priors_path=str(f))


def test_episode_shorter_than_its_skills_is_a_clear_error(fetch_dataset, tmp_path):
    f = tmp_path / "many.txt"
    f.write_text("\n".join(f"Skill number {i}." for i in range(40)))  # demos are ~30 frames long
    with pytest.raises(AlignmentError, match="fewer than the 40 skills"):
        make_casil(fetch_dataset, priors_path=str(f))


def test_new_policy_without_dataset_is_a_clear_error():
    from lerobot_casil.policies.casil.configuration_casil import CasILConfig
    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy

    cfg = CasILConfig(device="cpu")
    from lerobot.configs import FeatureType, PolicyFeature

    cfg.input_features = {"observation.state": PolicyFeature(FeatureType.STATE, (3,))}
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (2,))}
    with pytest.raises(ValueError, match="needs its training dataset"):
        CasILPolicy(cfg)


def test_unknown_task_in_multi_task_policy_raises(trained):
    policy, _, _ = trained
    with pytest.raises(ValueError, match="knows the tasks"):
        policy.tasks.append("another task")
        try:
            policy._task_ids({"task": ["what is this"]}, 1, "cpu")
        finally:
            policy.tasks.pop()


def test_image_observations_train_and_act(tmp_path):
    from lerobot_casil.collect import collect

    root = tmp_path / "fetch_images"
    collect("fetch", 3, root, "local/casil_fetch", seed=1, images=True, progress=False)
    policy, meta = make_casil(root, history_length=4)
    assert "observation.image" in policy.config.image_features
    history = train_steps(policy, meta, root, steps=4, batch_size=4)
    assert all(np.isfinite(h["loss"]) for h in history)
    actions, skills = _rollout(policy, meta, steps=5, obs_type="pixels_agent_pos")
    assert actions.shape == (5, 4) and np.all(np.isfinite(actions)) and skills[0] is not None
