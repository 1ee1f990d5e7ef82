"""The paper's baselines (BC, H-BC) in-process: learning, save/reload, H-BC's EM likelihood, naming."""


import numpy as np
import pytest
import torch
from support.policies import assert_reloads_give_identical_actions, make_any, rollout, train_steps

from lerobot_casil.priors import PriorFileError


@pytest.fixture(scope="module")
def trained_bc(fetch_dataset):
    policy, meta = make_any("bc", fetch_dataset)
    return policy, meta, train_steps(policy, meta, fetch_dataset, steps=80)


@pytest.fixture(scope="module")
def trained_hbc(fetch_dataset):
    policy, meta = make_any("hbc", fetch_dataset)
    return policy, meta, train_steps(policy, meta, fetch_dataset, steps=80)


def _mean(history, key, sl):
    return float(np.mean([h[key] for h in history[sl]]))


def test_bc_loss_falls(trained_bc):
    _, _, history = trained_bc
    assert _mean(history, "loss", slice(-10, None)) < 0.3 * _mean(history, "loss", slice(0, 10))


def test_hbc_marginal_likelihood_rises_and_actions_fit(trained_hbc):
    _, _, history = trained_hbc
    assert _mean(history, "nll_per_step", slice(-10, None)) < _mean(history, "nll_per_step", slice(0, 10)) - 1.0
    assert _mean(history, "action_mse", slice(-10, None)) < 0.3 * _mean(history, "action_mse", slice(0, 10))


def test_hbc_takes_k_from_the_priors_without_reading_their_texts(trained_hbc, fetch_dataset, tmp_path):
    policy, _, _ = trained_hbc
    assert policy.config.num_options == 4  # the Fetch prior file has four skills
    assert policy.transition.option_in.num_embeddings == 5  # K options plus "start"
    assert not hasattr(policy.config, "task_priors")  # the texts are not kept
    with pytest.raises(PriorFileError):
        make_any("hbc", fetch_dataset, priors_path=str(tmp_path))  # no prior file there
    explicit, _ = make_any("hbc", fetch_dataset, priors_path=str(tmp_path), num_options=3)  # priors not needed
    assert explicit.config.num_options == 3


def test_reload_in_a_fresh_process_gives_identical_actions(trained_bc, trained_hbc, tmp_path):
    assert_reloads_give_identical_actions([(p, meta.stats) for p, meta, _ in (trained_bc, trained_hbc)], tmp_path)


def test_hbc_infers_its_option_online_and_reset_forgets_it(trained_hbc):
    policy, meta, _ = trained_hbc
    actions, options = rollout(policy, meta.stats, steps=30, probe=lambda p: p.current_options()[0])
    assert np.all(np.isfinite(actions))
    assert all(0 <= o < policy.config.num_options for o in options)
    policy.reset()
    assert policy.current_options() == []


def test_hbc_detects_windows_that_begin_at_the_episode_start(trained_hbc):
    policy, meta, _ = trained_hbc
    w = policy.config.history_length
    start = int(meta.episodes["dataset_from_index"][1])
    batch = {
        "index": torch.tensor([start + w - 1, start + w]),
        "episode_index": torch.tensor([1, 1]),
    }
    no_padding = torch.ones(2, w, dtype=torch.bool)
    assert policy._window_starts_episode(batch, no_padding).tolist() == [True, False]
