"""When a skill ends at run time: the steps-left threshold in steps, its part relative to the skill's length
(`termination_fraction`), the duration safety net, a skill that stalls past its predicted duration
(`stall_patience`), and no ending while nothing is left to do."""

import json

import numpy as np
import pytest
import torch

from lerobot_casil.policies.casil.cognition import DONE
from lerobot_casil.policies.casil.configuration_casil import CasILConfig
from lerobot_casil.policies.casil.rollout import RolloutState


def state(elapsed: list[int], slots_left: bool = True) -> RolloutState:
    b = len(elapsed)
    st = RolloutState.start(torch.zeros(b, dtype=torch.long), window=4, dim=8, option_emb=torch.zeros(3, 8),
                            slot_valid=torch.ones(b, 3, dtype=torch.bool), commanded=[[] for _ in range(b)])
    st.elapsed = torch.tensor(elapsed)
    st.duration = torch.full((b,), 1000.0)  # the safety net out of the way
    if not slots_left:
        st.status[:] = DONE  # every slot of the prior done: this is the last skill
    return st


def test_a_fixed_threshold_in_steps_ends_a_long_skill_only_at_its_very_end():
    # A 60-step skill 3 steps before its predicted end, a 12-step skill 1 step before.
    st = state([57, 11])
    assert st.skill_ended(torch.tensor([3.0, 1.0]), 0.5, 0.0, 2.0).tolist() == [False, False]
    assert st.skill_ended(torch.tensor([0.4, 0.4]), 0.5, 0.0, 2.0).tolist() == [True, True]


def test_the_fraction_scales_the_threshold_with_the_skills_predicted_length():
    st = state([57, 11, 9])
    ended = st.skill_ended(torch.tensor([3.0, 1.0, 3.0]), 0.5, 0.1, 2.0).tolist()
    # 3 < 0.1 * 60; 1 < 0.1 * 12; a short skill with 3 of its 12 steps left goes on (3 > 1.2).
    assert ended == [True, True, False]
    # The steps threshold stays the floor: a short skill ends below 0.5 steps left even where 10 % is less.
    assert state([3]).skill_ended(torch.tensor([0.3]), 0.5, 0.1, 2.0).tolist() == [True]


def test_the_safety_net_and_the_last_skill():
    st = state([20])
    st.duration = torch.tensor([10.0])
    assert st.skill_ended(torch.tensor([50.0]), 0.5, 0.1, 2.0).tolist() == [True]  # ran 2 x its duration
    assert state([57], slots_left=False).skill_ended(torch.tensor([0.0]), 0.5, 0.1, 2.0).tolist() == [False]


def _run(st: RolloutState, estimates: list[float], patience: float) -> int | None:
    """Feed the per-step steps-left `estimates` of one skill (as `CasILPolicy._step` does: one step run, then the
    check); the in-skill step at which it ended, or None."""
    for est in estimates:
        st.elapsed = st.elapsed + 1
        if bool(st.skill_ended(torch.tensor([est]), 0.5, 0.02, 2.0, stall_patience=patience)[0]):
            return int(st.elapsed[0])
    return None


def stalled_estimates(duration: int, stall_at: int, level: float, length: int) -> list[float]:
    """A skill's estimates falling one step per step until `stall_at`, then flat at about `level` with +-1.5
    steps of noise (the head looking at a state that no longer changes)."""
    rng = np.random.default_rng(0)
    falling = [float(duration - t) for t in range(1, stall_at + 1)]
    return falling + [level + float(rng.uniform(-1.5, 1.5)) for _ in range(length - stall_at)]


def test_a_skill_that_stalls_past_its_predicted_duration_ends_after_the_patience():
    # Predicted duration 100; the estimate stops falling at step 60 and sits at ~28 steps left for good.
    estimates = stalled_estimates(100, 60, 28.0, 300)
    st = state([0])
    st.duration = torch.tensor([100.0])
    ended = _run(st, estimates, 0.25)
    # Not before the predicted duration; then within 25 steps of no new low (the last low came after step 60).
    assert ended is not None and 100 <= ended <= 100 + 25
    # Off (0): the stall runs on to the safety net at 2 x 100 steps.
    off = state([0])
    off.duration = torch.tensor([100.0])
    assert _run(off, estimates, 0.0) == 200


def test_a_slow_skill_that_still_makes_progress_is_not_cut_short():
    # The skill takes 170 steps where 100 were predicted, but its estimate keeps falling (half a step per step,
    # with noise of +-2 steps): past its duration it goes on, and it ends by the steps-left threshold.
    rng = np.random.default_rng(1)
    estimates = [max(0.0, 85.0 - 0.5 * t + float(rng.uniform(-2, 2))) for t in range(1, 171)]
    st = state([0])
    st.duration = torch.tensor([100.0])
    ended = _run(st, estimates, 0.25)
    assert ended is not None and ended >= 160
    off = state([0])
    off.duration = torch.tensor([100.0])
    assert _run(off, estimates, 0.0) == ended  # the steps-left threshold ended it, as it does without the rule


def test_a_stall_before_the_predicted_duration_does_not_end_the_skill():
    estimates = stalled_estimates(100, 20, 80.0, 95)  # flat from step 20, the episode checked until step 95
    st = state([0])
    st.duration = torch.tensor([100.0])
    assert _run(st, estimates, 0.25) is None


def test_the_stall_counters_restart_with_each_skill():
    st = state([0])
    st.duration = torch.tensor([10.0])
    _run(st, [5.0] * 5, 0.25)  # an early low at step 1
    st.begin_skills(torch.tensor([True]))
    assert st.elapsed.tolist() == [0] and st.lowest_remaining.tolist() == [float("inf")]
    # The new skill's estimates fall all the way: the old skill's low must not make it look stalled.
    assert _run(st, [float(12 - t) for t in range(1, 13)], 0.25) == 12


@pytest.mark.parametrize("field, value", [("termination_fraction", 1.0), ("termination_fraction", -0.1),
                                          ("termination_threshold", -1.0), ("stall_patience", -0.1)])
def test_bad_termination_settings_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        CasILConfig(**{field: value})


def _skill_policy(termination_input: str, step_positions: str = "skill", termination_clock: bool = False,
                  action_input: str = "history"):
    from lerobot_casil.policies.casil.skill_policy import SkillPolicy

    cfg = CasILConfig(text_encoder="hashing", termination_input=termination_input, dropout=0.0,
                      task_priors={"t": ["a", "b"]}, step_positions=step_positions,
                      termination_clock=termination_clock, skill_local_history=True,  # a window of one skill
                      action_input=action_input)
    cfg.text_feature_dim = 16
    torch.manual_seed(0)
    return SkillPolicy(cfg, action_dim=3).eval(), cfg


def _one_skill_window(policy, d: int, w: int):
    """Random inputs of a full one-skill window: the skill's first token, the steps' tokens, their validity and
    in-skill steps, and the same window with every step but the current one replaced."""
    first = policy.condition(torch.randn(1, d), torch.randn(1, 16))
    tokens, valid = torch.randn(1, w, d), torch.ones(1, w, dtype=torch.bool)
    other_past = tokens.clone()
    other_past[:, :-1] = torch.randn(1, w - 1, d)
    return first, tokens, valid, torch.arange(w)[None], other_past


@pytest.mark.parametrize("termination_input", ["history", "state"])
def test_the_state_read_steps_left_head_ignores_the_skills_past_and_its_clock(termination_input):
    """With termination_input="state" the steps-left estimate at the current step depends on the skill and the
    current observation only: neither the earlier steps of the skill nor the in-skill step count moves it (the
    history-read head, the default, depends on both: the test fails if the "state" head reads the transformer)."""
    policy, cfg = _skill_policy(termination_input)
    d, w = cfg.dim_model, cfg.history_length
    first, tokens, valid, steps, other_past = _one_skill_window(policy, d, w)
    with torch.no_grad():
        actions, left = policy.act(first, tokens, valid, steps)
        past_actions, left_past = policy.act(first, other_past, valid, steps)
        _, left_later = policy.act(first, tokens, valid, steps + 40)
        _, left_other_skill = policy.act(policy.condition(torch.randn(1, d), torch.randn(1, 16)), tokens, valid, steps)
    assert not torch.allclose(actions[:, -1], past_actions[:, -1])  # the action head reads the history either way
    assert not torch.allclose(left[:, -1], left_other_skill[:, -1])  # and every head reads the skill
    ignores_past = torch.allclose(left[:, -1], left_past[:, -1]) and torch.allclose(left[:, -1], left_later[:, -1])
    assert ignores_past == (termination_input == "state")


@pytest.mark.parametrize("step_positions, clock", [("skill", False), ("window", False), ("window", True)])
def test_window_positions_make_the_actions_independent_of_the_time_in_the_skill(step_positions, clock):
    """With step_positions="window" the same observations give the same actions whether the skill started 8 or
    48 steps ago (in-skill positions move them); the observations still matter either way. The steps-left
    estimate reads the time in the skill with in-skill positions, or with window positions through
    `termination_clock` only."""
    policy, cfg = _skill_policy("history", step_positions, clock)
    d, w = cfg.dim_model, cfg.history_length
    first = policy.condition(torch.randn(1, d), torch.randn(1, 16))
    tokens, valid = torch.randn(1, w, d), torch.ones(1, w, dtype=torch.bool)
    steps = torch.arange(w)[None]
    with torch.no_grad():
        actions, left = policy.act(first, tokens, valid, steps)
        later, left_later = policy.act(first, tokens, valid, steps + 40)
        other_obs, _ = policy.act(first, torch.randn(1, w, d), valid, steps)
    assert not torch.allclose(actions[:, -1], other_obs[:, -1])
    assert torch.allclose(actions, later) == (step_positions == "window")
    assert torch.allclose(left, left_later) == (step_positions == "window" and not clock)


def test_when_lost_even_the_last_skill_ends_and_reopen_marks_later_slots_to_do():
    last = state([57], slots_left=False)
    last.duration[:] = 20.0  # 57 steps run: past 2 x 20
    assert last.skill_ended(torch.tensor([5.0]), 0.5, 0.0, 2.0).tolist() == [False]
    assert last.skill_ended(torch.tensor([5.0]), 0.5, 0.0, 2.0, recognise_when_lost=True).tolist() == [True]
    assert last.lost.tolist() == [True]  # overran
    done_last = state([10], slots_left=False)
    assert done_last.skill_ended(torch.tensor([0.2]), 0.5, 0.0, 2.0).tolist() == [False]
    assert done_last.skill_ended(torch.tensor([0.2]), 0.5, 0.0, 2.0, recognise_when_lost=True).tolist() == [True]
    assert done_last.lost.tolist() == [True]  # the chain is over, the episode is not
    on_time = state([10, 10])
    ended = on_time.skill_ended(torch.tensor([0.2, 5.0]), 0.5, 0.0, 2.0, recognise_when_lost=True).tolist()
    assert ended == [True, False] and on_time.lost.tolist() == [False, False]  # the chain goes on as usual
    last.reopen(torch.tensor([0]), torch.tensor([1]), torch.ones(1, 3, dtype=torch.bool))
    assert last.status[0].tolist() == [DONE, 0, 0]  # slot 1 and the ones after it are to do again


@pytest.mark.parametrize("recognise", [False, True])
def test_when_lost_the_generator_decides_with_the_chain_hidden(fetch_dataset, recognise):
    from support.policies import make_casil, rollout

    # A safety net of 1 % of the predicted duration: every skill overruns after its first step.
    policy, meta = make_casil(fetch_dataset, history_length=4, max_duration_factor=0.01,
                              recognise_when_lost=recognise)
    seen, decide = [], policy._cognition

    def spy(*args):
        seen.append(args[7].tolist())  # chain_known
        return decide(*args)

    policy._cognition = spy
    rollout(policy, meta.stats, steps=8)
    known = [k for call in seen for k in call]
    assert known[0] is True  # the first decision of an episode reads the (empty) chain
    assert (False in known) == recognise


@pytest.mark.parametrize("patience", [0.0, 0.01])
def test_the_policy_ends_a_stalled_skill_only_with_stall_patience(fetch_dataset, patience):
    """Through `select_action`: a low level whose steps-left estimate never falls (a constant 50) keeps its
    first skill for the whole rollout without the rule (the safety net far away), and with it hands over to the
    next skill once the predicted duration has run."""
    from support.policies import make_casil, rollout

    policy, meta = make_casil(fetch_dataset, history_length=4, max_duration_factor=1000.0, stall_patience=patience)
    act = policy.low_level.act

    def flat_estimate(*args):
        actions, log_remaining = act(*args)
        return actions, torch.full_like(log_remaining, float(np.log1p(50.0)))

    policy.low_level.act = flat_estimate
    probes = rollout(policy, meta.stats, steps=30, probe=lambda p: (int(p._state.chain[0]), float(p._state.duration[0])))[1]
    chains = [c for c, _ in probes]
    if patience == 0:
        assert chains == [1] * 30
    else:
        first_duration = probes[0][1]
        assert first_duration < 29  # the generator's H is short enough for the rule to act within the rollout
        assert max(chains) > 1 and chains.index(2) >= first_duration


def test_a_checkpoint_from_before_window_positions_loads_with_in_skill_positions(fetch_dataset, tmp_path):
    """Checkpoints written before `step_positions` and `termination_clock` existed (no such fields in
    config.json) were trained with in-skill positions: they load with those, not the new defaults, and act as
    before."""
    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy
    from support.policies import make_casil, rollout

    policy, meta = make_casil(fetch_dataset, history_length=4, step_positions="skill", dropout=0.0)
    policy.eval()
    policy.save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    del config["step_positions"], config["termination_clock"]
    (tmp_path / "config.json").write_text(json.dumps(config))
    loaded = CasILPolicy.from_pretrained(tmp_path)
    assert loaded.config.step_positions == "skill" and CasILConfig().step_positions == "window"
    assert loaded.config.termination_clock is False
    expected, _ = rollout(policy, meta.stats, steps=6)
    assert np.array_equal(rollout(loaded, meta.stats, steps=6)[0], expected)


@pytest.mark.parametrize("action_input", ["history", "state"])
def test_state_read_actions_ignore_the_skills_past_while_the_steps_left_head_reads_it(action_input):
    """With action_input="state" the action at a step depends on the skill and that step's observation only:
    other earlier steps leave it unchanged (the default history-read head moves with them; the test fails if the
    "state" action head reads the transformer). The steps-left head reads the history either way."""
    policy, cfg = _skill_policy("history", action_input=action_input)
    d, w = cfg.dim_model, cfg.history_length
    first, tokens, valid, steps, other_past = _one_skill_window(policy, d, w)
    other_now = tokens.clone()
    other_now[:, -1] = torch.randn(1, d)
    with torch.no_grad():
        actions, left = policy.act(first, tokens, valid, steps)
        past_actions, left_past = policy.act(first, other_past, valid, steps)
        now_actions, _ = policy.act(first, other_now, valid, steps)
        skill_actions, _ = policy.act(policy.condition(torch.randn(1, d), torch.randn(1, 16)), tokens, valid, steps)
    assert not torch.allclose(left[:, -1], left_past[:, -1])  # the steps-left head reads the skill's past
    assert not torch.allclose(actions[:, -1], now_actions[:, -1])  # every action head reads the current step
    assert not torch.allclose(actions[:, -1], skill_actions[:, -1])  # and the skill
    assert torch.allclose(actions[:, -1], past_actions[:, -1]) == (action_input == "state")
