"""CasIL policy behaviour after in-process training: learning, inference state, steering, save/reload."""

import numpy as np
import pytest
import torch
from support.policies import assert_reload_gives_identical_actions, make_casil, rollout, train_steps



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
    assert any(k.startswith("targets.") for k, _ in policy.named_buffers())
    assert not any(k.startswith("targets.") for k in policy.state_dict())  # alignment tables are not saved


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


def test_unknown_task_in_multi_task_policy_raises(trained):
    policy, _, _ = trained
    with pytest.raises(ValueError, match="knows the tasks"):
        policy.tasks.append("another task")
        try:
            policy._task_ids({"task": ["what is this"]}, 1, "cpu")
        finally:
            policy.tasks.pop()


def test_cached_rollout_equals_recomputing_every_step_from_raw_observations(trained):
    """select_action keeps encoded observations and per-episode option embeddings between steps; recomputing
    each step from the raw observations (no cache) must give the same actions and options: the generator reads
    the current skill's steps, the low level (the default window across switches) the episode's last W steps
    with those of earlier skills marked."""
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_casil.bench.envs.fetch import FetchPickPlaceEnv
    from lerobot_casil.policies.casil.cognition import slot_status
    from lerobot_casil.policies.common.encoders import observation_inputs

    policy, meta, _ = trained
    cfg, w = policy.config, policy.config.history_length
    pre, _ = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    env = FetchPickPlaceEnv()
    obs, _ = env.reset(seed=5)
    policy.reset()
    seen, longest, switches, marked_any = [], 0, 0, False
    for _ in range(40):
        batch = pre({**preprocess_observation({k: v[None] for k, v in obs.items()}), "task": [env.task]})
        cached = policy.select_action(batch)
        st = policy._state
        option, elapsed, chain = int(st.option[0]), int(st.elapsed[0]), int(st.chain[0])
        seen.append(observation_inputs(batch))
        longest = max(longest, elapsed)
        with torch.inference_mode():
            skill = seen[len(seen) - elapsed :][-w:]  # raw observations of the active skill, last W
            tokens = torch.cat([policy.obs_encoder(o, (1,)) for o in skill])[None]
            n = tokens.shape[1]
            tokens = torch.cat([torch.zeros(1, w - n, cfg.dim_model), tokens], dim=1)  # right-aligned
            valid = (torch.arange(w) >= w - n)[None]
            recent = torch.cat([policy.obs_encoder(o, (1,)) for o in seen[-w:]])[None]  # the episode's last W
            m = recent.shape[1]
            recent = torch.cat([torch.zeros(1, w - m, cfg.dim_model), recent], dim=1)
            in_window = (torch.arange(w) >= w - m)[None]
            earlier = in_window & ~valid
            marked_any = marked_any or bool(earlier.any())
            steps = (elapsed - 1 - (w - 1 - torch.arange(w))).clamp(0, cfg.max_skill_steps - 1)[None]
            option_emb = policy.option_embeddings()
            task = st.task
            if elapsed == 1:  # the generator chose this skill from its first observation
                switches += 1
                executed = st.executed[:, : chain - 1]  # the options run before this one
                before = slot_status(policy.task_option_ids[task], policy.task_option_valid[task], executed,
                                     torch.tensor([chain - 1]))
                logits, _ = policy._cognition(task, tokens, valid, steps, before, executed, torch.tensor([chain - 1]),
                                              torch.tensor([True]), option_emb)
                assert int(policy.task_option_ids[task, logits.argmax(-1)]) == option
            assert cfg.marks_earlier_skills
            actions, _ = policy.low_level(option_emb[[option]], policy.goal_text_emb[task], recent, in_window, steps,
                                          earlier)
        torch.testing.assert_close(cached, actions[:, -1], rtol=1e-5, atol=1e-6)
        obs, *_ = env.step(policy_action_to_env(cached, meta))
    assert longest > w and switches >= 2, (longest, switches)  # the window slid and skills switched
    assert marked_any


def policy_action_to_env(action, meta):
    """Un-normalise a policy action (MEAN_STD) into the env's action space."""
    stats = meta.stats["action"]
    return (action[0].numpy() * np.asarray(stats["std"]) + np.asarray(stats["mean"])).astype(np.float32)


def test_set_skill_and_skill_order_steer_the_skills(trained):
    policy, meta, _ = trained
    priors = policy.config.task_priors[policy.tasks[0]]
    order = [priors[2], priors[0], priors[3]]  # an order the demos never show
    policy.reset()
    policy.set_skill_order(order)
    _, skills = rollout(policy, meta.stats, steps=40, probe=lambda p: p.current_skill, reset=False)
    assert list(dict.fromkeys(skills))[: len(order)] == order

    def switch_at_5(p):
        if p._state is not None and int(p._state.elapsed[0]) == 5 and p.current_skill == priors[0]:
            p.set_skill(3)  # by index: the last skill, from the next step on
        return p.current_skill

    policy.reset()
    _, skills = rollout(policy, meta.stats, steps=12, probe=switch_at_5, reset=False)
    assert skills[:5] == [priors[0]] * 5 and skills[5] == priors[3], skills


def test_unknown_skill_is_a_clear_error_listing_the_known_skills(trained):
    policy, meta, _ = trained
    priors = policy.config.task_priors[policy.tasks[0]]
    rollout(policy, meta.stats, steps=1)
    with pytest.raises(ValueError, match="Unknown skill 'Dance.'.*Known skills") as err:
        policy.set_skill("Dance.")
    assert priors[0] in str(err.value)
    with pytest.raises(ValueError, match="out of range"):
        policy.set_skill(7)
    with pytest.raises(ValueError, match="skill_order entry 'Dance.'"):
        type(policy.config)(task_priors=policy.config.task_priors, skill_order=["Dance."])
    policy.reset()


def test_skill_order_config_is_applied_at_every_episode(trained):
    policy, meta, _ = trained
    priors = policy.config.task_priors[policy.tasks[0]]
    policy.config.skill_order = ["3", priors[1]]
    try:
        for seed in (3, 4):
            _, skills = rollout(policy, meta.stats, steps=30, seed=seed, probe=lambda p: p.current_skill)
            assert list(dict.fromkeys(skills))[:2] == [priors[3], priors[1]]
    finally:
        policy.config.skill_order = []


def test_run_time_option_embeddings_are_cached_until_the_weights_change(trained):
    policy, _, _ = trained
    original = {k: v.clone() for k, v in policy.state_dict().items()}
    emb = policy._run_time_option_embeddings()
    assert policy._run_time_option_embeddings() is emb  # cached
    # Both the trained weights and their average (where the policy keeps one) change, so the weights it acts
    # with change in either mode.
    changed = {k: v + 1.0 if k in ("option_id_emb.weight", "weight_average.option_id_emb__weight") else v
               for k, v in original.items()}
    try:
        policy.load_state_dict(changed)
        new_emb = policy._run_time_option_embeddings()
        assert not torch.equal(new_emb, emb)
        with torch.no_grad():
            torch.testing.assert_close(new_emb, policy.option_embeddings())
    finally:
        policy.load_state_dict(original)
    with torch.no_grad():
        torch.testing.assert_close(policy._run_time_option_embeddings(), emb)


def _remaining_just_past_skill_ends(policy, meta, root) -> float:
    """Mean remaining steps the low level predicts on demo frames 1-4 past a skill's end, conditioned on that
    (ended) skill: what decides, at run time, whether a skill that missed its exact end state still ends."""
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    ds = LeRobotDataset("local/casil_fetch", root=root, delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    targets = policy.targets
    into = targets.frame - targets.start
    picked = ((targets.position > 0) & (into >= 1) & (into <= 4)).nonzero().squeeze(1)
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    batch = pre(torch.utils.data.default_collate([ds[int(i)] for i in picked]))
    policy.eval()
    with torch.no_grad():
        p = policy._cognition_pass(batch)
        w = p.windows
        option_vec, _, valid, steps = targets.overshoot(w, p.option_emb[w.option], p.option_emb,
                                                        policy.config.termination_overshoot,
                                                        policy.config.max_skill_steps, share=1.0)
        context, earlier = policy.low_level_window(w.in_window, valid)
        _, log_remaining = policy.low_level(option_vec, policy.goal_text_emb[w.task], p.tokens, context, steps,
                                            earlier)
    return float(torch.expm1(log_remaining[:, -1]).mean())


def test_termination_overshoot_teaches_a_skill_to_end_just_past_its_end(trained, fetch_dataset):
    """Trained with termination_overshoot (the default), the low level of a skill predicts about 0 steps left
    just past that skill's end, so the skill ends at run time; trained without, it predicts more steps left."""
    policy, meta, _ = trained
    assert policy.config.termination_overshoot > 0
    without, _ = make_casil(fetch_dataset, termination_overshoot=0)
    train_steps(without, meta, fetch_dataset, steps=150)
    with_overshoot = _remaining_just_past_skill_ends(policy, meta, fetch_dataset)
    without_overshoot = _remaining_just_past_skill_ends(without, meta, fetch_dataset)
    assert with_overshoot < policy.config.termination_threshold * 2, (with_overshoot, without_overshoot)
    assert without_overshoot > 2 * with_overshoot, (with_overshoot, without_overshoot)
