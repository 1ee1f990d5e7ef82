"""The low level's skill-local history (`skill_local_history`): its window starts afresh at every skill switch
(the default) or runs across switches (the ablation), in training and at run time alike; the cognition generator
reads the current skill's steps either way. With `mark_earlier_skills` the steps of earlier skills in a window
across switches carry a segment embedding of their own."""

import numpy as np
import pytest
import torch
from support.policies import make_casil, rollout, train_steps


def _spy(policy, ends_at: set[int] | None = None):
    """Record the number of valid history slots the low level and the generator get at each call, and the low
    level's `earlier` masks. With `ends_at`, the low level's steps-left estimate is 0 at those calls and 50 at
    the others, so a skill ends exactly there."""
    low, gen, marks = [], [], []
    act, decide = policy.low_level.act, policy._cognition

    def low_level_act(first, tokens, valid, steps, earlier=None):
        low.append(valid.sum(1).tolist())
        marks.append(None if earlier is None else earlier.sum(1).tolist())
        actions, log_remaining = act(first, tokens, valid, steps, earlier)
        if ends_at is not None:
            log_remaining = torch.full_like(log_remaining, 0.0 if len(low) - 1 in ends_at else float(np.log1p(50)))
        return actions, log_remaining

    def cognition(task, tokens, valid, *args):
        gen.append(valid.sum(1).tolist())
        return decide(task, tokens, valid, *args)

    policy.low_level.act, policy._cognition = low_level_act, cognition
    return low, gen, marks


@pytest.mark.parametrize("skill_local", [True, False])
def test_at_run_time_the_window_resets_at_each_switch_only_when_skill_local(fetch_dataset, skill_local):
    policy, meta = make_casil(fetch_dataset, history_length=4, max_duration_factor=1000.0,
                              skill_local_history=skill_local, mark_earlier_skills=False)
    low, gen, _ = _spy(policy, ends_at={1, 7})  # skills start at steps 0, 2 and 8
    rollout(policy, meta.stats, steps=12)
    assert gen == [[1]] * 3  # the generator reads the new skill's first step only
    expected = [1, 2, 1, 2, 3, 4, 4, 4, 1, 2, 3, 4] if skill_local else [1, 2, 3, 4, 4, 4, 4, 4, 4, 4, 4, 4]
    assert [row[0] for row in low] == expected


def _trained_windows(root, **overrides):
    """Two training steps of a 4-step-window policy: the batches' windows and what the low level got."""
    policy, meta = make_casil(root, history_length=4, termination_overshoot=0, **overrides)
    windows, targets = [], policy.targets.windows

    def spy(*args):
        windows.append(targets(*args))
        return windows[-1]

    policy.targets.windows = spy
    low, _, marks = _spy(policy)
    train_steps(policy, meta, root, steps=2)
    return windows, low, marks


@pytest.mark.parametrize("skill_local, marked", [(True, False), (False, False), (False, True)])
def test_in_training_the_low_level_reads_the_skill_or_the_whole_window(fetch_dataset, skill_local, marked):
    windows, low, marks = _trained_windows(fetch_dataset, skill_local_history=skill_local,
                                           mark_earlier_skills=marked)
    for w, seen, mark in zip(windows, low, marks, strict=True):
        assert bool((w.in_window & ~w.valid).any())  # the batch has frames whose window reaches the previous skill
        expected = w.valid if skill_local else w.in_window
        assert seen == expected.sum(1).tolist()
        # The marked slots: the real frames before the skill's start.
        assert mark == ((w.in_window & ~w.valid).sum(1).tolist() if marked else None)


def test_at_run_time_the_marked_slots_are_the_earlier_skills_steps(fetch_dataset):
    policy, meta = make_casil(fetch_dataset, history_length=4, max_duration_factor=1000.0,
                              skill_local_history=False, mark_earlier_skills=True)
    low, gen, marks = _spy(policy, ends_at={1, 7})  # skills start at steps 0, 2 and 8
    rollout(policy, meta.stats, steps=12)
    assert gen == [[1]] * 3
    assert [row[0] for row in low] == [1, 2, 3, 4, 4, 4, 4, 4, 4, 4, 4, 4]
    # The window's slots older than the active skill's start: none in the first skill, then the first skill's
    # two steps fall out of the window as the second runs, and so on.
    assert [row[0] for row in marks] == [0, 0, 2, 2, 1, 0, 0, 0, 3, 2, 1, 0]


def test_the_mark_changes_what_the_low_level_reads(fetch_dataset):
    """The same window, marked or not, gives other actions: the segment embedding reaches the transformer (a
    low level that dropped the mark would act the same)."""
    policy, _ = make_casil(fetch_dataset, history_length=4, skill_local_history=False, mark_earlier_skills=True)
    low = policy.low_level.eval()
    d = policy.config.dim_model
    torch.manual_seed(0)
    first, tokens = torch.randn(1, d), torch.randn(1, 4, d)
    valid, steps = torch.ones(1, 4, dtype=torch.bool), torch.zeros(1, 4, dtype=torch.long)
    unmarked, _ = low.act(first, tokens, valid, steps, torch.zeros_like(valid))
    marked, _ = low.act(first, tokens, valid, steps, torch.tensor([[True, True, False, False]]))
    assert not torch.allclose(unmarked[:, -1], marked[:, -1], atol=1e-5)
    with pytest.raises(ValueError, match="earlier"):
        low.act(first, tokens, valid, steps)


def test_the_skill_local_window_has_nothing_to_mark(fetch_dataset):
    policy, _ = make_casil(fetch_dataset, skill_local_history=True, mark_earlier_skills=True)
    assert policy.low_level.segment is None
    assert make_casil(fetch_dataset)[0].low_level.segment is not None  # the default marks


def test_a_checkpoint_from_before_the_marks_loads_as_the_skill_local_low_level(fetch_dataset, tmp_path):
    """Checkpoints written before the window ran across switches (config.json without the two fields) load with
    the skill-local window they were trained with, and act as they did."""
    import json

    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy

    policy, meta = make_casil(fetch_dataset, skill_local_history=True, mark_earlier_skills=False)
    policy.save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    for key in ("skill_local_history", "mark_earlier_skills"):
        del config[key]
    (tmp_path / "config.json").write_text(json.dumps(config))
    loaded = CasILPolicy.from_pretrained(tmp_path)
    assert loaded.config.skill_local_history and loaded.low_level.segment is None
    expected, _ = rollout(policy.eval(), meta.stats, steps=6)
    actions, _ = rollout(loaded.eval(), meta.stats, steps=6)
    np.testing.assert_allclose(actions, expected, atol=1e-6)
