"""The cognition generator's view of the prior: slot status after the options run so far, each slot's place in
the chain, the chain `set_skill` leaves, and new tasks added to a policy from their priors alone."""

import pytest
import torch
from support.policies import make_casil, rollout

from lerobot_casil.policies.casil.cognition import DONE, TO_DO, UNKNOWN, chain_codes, slot_status
from lerobot_casil.priors import PriorFileError, write_prior_file

A, B, C, D = 10, 11, 12, 13  # option ids


def status_of(prior, executed):
    slots = torch.tensor([prior])
    valid = torch.ones_like(slots, dtype=torch.bool)
    run = torch.tensor([executed + [0] * (len(prior) - len(executed))])
    return slot_status(slots, valid, run, torch.tensor([len(executed)]))[0].tolist()


def test_slot_status_marks_the_first_slot_still_to_do_of_each_option_run():
    assert status_of([A, B, C, D], []) == [TO_DO] * 4
    assert status_of([A, B, C, D], [A, B]) == [DONE, DONE, TO_DO, TO_DO]
    assert status_of([A, B, C, D], [A, C]) == [DONE, TO_DO, DONE, TO_DO]  # a detour: C before B
    assert status_of([A, B, A, C], [A, B, A]) == [DONE, DONE, DONE, TO_DO]  # a skill listed twice, run twice
    assert status_of([A, B, C], [D, A]) == [DONE, TO_DO, TO_DO]  # an option outside the prior marks nothing


def test_chain_codes_rank_the_slots_still_to_do_in_prior_order():
    status = torch.tensor([[DONE, TO_DO, DONE, TO_DO, TO_DO], [UNKNOWN] * 5])
    valid = torch.tensor([[True] * 5, [True, True, True, False, False]])
    codes = chain_codes(status, valid).tolist()
    assert codes[0] == [1, 2, 1, 3, 4]  # done, next to do, done, second, third
    assert codes[1] == [0] * 5  # the chain is hidden


def test_set_skill_enters_the_chain_the_next_decision_sees(fetch_dataset):
    policy, meta = make_casil(fetch_dataset, history_length=4)
    policy.eval()
    rollout(policy, meta.stats, steps=1)
    policy.set_skill(2)
    rollout(policy, meta.stats, steps=1, reset=False)
    st = policy._state
    forced = policy.resolve_skill(0, 2)
    assert int(st.chain[0]) == 2 and st.executed[0, :2].tolist()[-1] == forced
    assert st.status[0, 2] == DONE
    # The state's status, updated skill by skill, is the status of its chain.
    assert torch.equal(st.status, slot_status(policy.task_option_ids[st.task], policy.task_option_valid[st.task],
                                              st.executed, st.chain))


def test_add_tasks_from_priors_alone_and_through_the_checkpoint(fetch_dataset, tmp_path):
    policy, meta = make_casil(fetch_dataset, history_length=4)
    priors = policy.config.task_priors[policy.tasks[0]]
    new_task = "Do the last skill first, then the others."
    reordered = [priors[-1], *priors[:-1]]
    policy.save_pretrained(tmp_path / "ckpt")
    write_prior_file(tmp_path / "new" / "reordered.txt", new_task, reordered)

    from lerobot_casil.policies.casil.configuration_casil import CasILConfig
    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy

    config = CasILConfig.from_pretrained(tmp_path / "ckpt")
    config.extra_priors_path = str(tmp_path / "new")
    loaded = CasILPolicy.from_pretrained(tmp_path / "ckpt", config=config)
    assert loaded.config.task_priors[new_task] == reordered and len(loaded.options) == len(policy.options)
    for name, tensor in policy.state_dict().items():  # the trained weights are untouched
        if name not in ("goal_text_emb",):
            assert torch.equal(loaded.state_dict()[name], tensor), name
    torch.testing.assert_close(loaded.goal_text_emb[:1], policy.goal_text_emb)
    rollout_task(loaded, meta, new_task)
    assert int(loaded._state.task[0]) == loaded.tasks.index(new_task)
    with pytest.raises(ValueError, match="extra_priors_path"):  # a multi-task policy names the way to add one
        rollout_task(loaded, meta, "Yet another task.")
    with pytest.raises(PriorFileError, match="already known"):
        loaded.add_tasks({new_task: priors})


def rollout_task(policy, meta, task, reset=True):
    """One step of the Fetch env under another task string."""
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_casil.bench.envs.fetch import FetchPickPlaceEnv

    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    obs, _ = FetchPickPlaceEnv().reset(seed=0)
    batch = preprocess_observation({k: v[None] for k, v in obs.items()})
    batch["task"] = [task]
    if reset:
        policy.reset()
    return policy.select_action(pre(batch))


def test_a_task_with_a_new_skill_text_added_after_acting_runs_that_skill(fetch_dataset):
    policy, meta = make_casil(fetch_dataset, history_length=4)
    priors = policy.config.task_priors[policy.tasks[0]]
    rollout_task(policy, meta, policy.tasks[0])  # fills the run-time option embeddings
    policy.add_tasks({"Wave, then do the task.": ["Wave at the camera.", *priors]})
    assert policy.option_id_emb.num_embeddings == len(policy.options) == len(priors) + 1
    policy.reset()
    policy.set_skill("Wave at the camera.")
    rollout_task(policy, meta, "Wave, then do the task.", reset=False)
    assert policy.current_skill == "Wave at the camera."
