"""The low level's skill-local history (`skill_local_history`): its window starts afresh at every skill switch
(the default) or runs across switches (the ablation), in training and at run time alike; the cognition generator
reads the current skill's steps either way."""

import numpy as np
import pytest
import torch
from support.policies import make_casil, rollout, train_steps


def _spy(policy, ends_at: set[int] | None = None):
    """Record the number of valid history slots the low level and the generator get at each call. With `ends_at`,
    the low level's steps-left estimate is 0 at those calls and 50 at the others, so a skill ends exactly there."""
    low, gen = [], []
    act, decide = policy.low_level.act, policy._cognition

    def low_level_act(first, tokens, valid, steps):
        low.append(valid.sum(1).tolist())
        actions, log_remaining = act(first, tokens, valid, steps)
        if ends_at is not None:
            log_remaining = torch.full_like(log_remaining, 0.0 if len(low) - 1 in ends_at else float(np.log1p(50)))
        return actions, log_remaining

    def cognition(task, tokens, valid, *args):
        gen.append(valid.sum(1).tolist())
        return decide(task, tokens, valid, *args)

    policy.low_level.act, policy._cognition = low_level_act, cognition
    return low, gen


@pytest.mark.parametrize("skill_local", [True, False])
def test_at_run_time_the_window_resets_at_each_switch_only_when_skill_local(fetch_dataset, skill_local):
    policy, meta = make_casil(fetch_dataset, history_length=4, max_duration_factor=1000.0,
                              skill_local_history=skill_local)
    low, gen = _spy(policy, ends_at={1, 7})  # skills start at steps 0, 2 and 8
    rollout(policy, meta.stats, steps=12)
    assert gen == [[1]] * 3  # the generator reads the new skill's first step only
    expected = [1, 2, 1, 2, 3, 4, 4, 4, 1, 2, 3, 4] if skill_local else [1, 2, 3, 4, 4, 4, 4, 4, 4, 4, 4, 4]
    assert [row[0] for row in low] == expected


@pytest.mark.parametrize("skill_local", [True, False])
def test_in_training_the_low_level_reads_the_skill_or_the_whole_window(fetch_dataset, skill_local):
    policy, meta = make_casil(fetch_dataset, history_length=4, termination_overshoot=0,
                              skill_local_history=skill_local)
    windows, targets = [], policy.targets.windows

    def spy(*args):
        windows.append(targets(*args))
        return windows[-1]

    policy.targets.windows = spy
    low, _ = _spy(policy)
    train_steps(policy, meta, fetch_dataset, steps=2)
    for w, seen in zip(windows, low, strict=True):
        assert bool((w.in_window & ~w.valid).any())  # the batch has frames whose window reaches the previous skill
        expected = w.valid if skill_local else w.in_window
        assert seen == expected.sum(1).tolist()
