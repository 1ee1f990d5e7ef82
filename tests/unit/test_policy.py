"""CasIL policy behaviour, in-process: learning, inference state, save/reload, documented errors."""


import numpy as np
import pytest
from support.policies import make_casil, rollout, train_steps

from lerobot_casil.alignment import AlignmentError
from lerobot_casil.priors import PriorFileError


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


def test_image_observations_train_and_act(tmp_path):
    from lerobot_casil.bench.collect import collect

    root = tmp_path / "fetch_images"
    collect("fetch", 3, root, "local/casil_fetch", seed=1, images=True, progress=False)
    policy, meta = make_casil(root, history_length=4)
    assert "observation.image" in policy.config.image_features
    history = train_steps(policy, meta, root, steps=4, batch_size=4)
    assert all(np.isfinite(h["loss"]) for h in history)
    actions, skills = _rollout(policy, meta, steps=5, obs_type="pixels_agent_pos")
    assert actions.shape == (5, 4) and np.all(np.isfinite(actions)) and skills[0] is not None


def test_alignment_neighbours_reaches_the_aligner_and_is_validated(fetch_dataset, monkeypatch):
    import lerobot_casil.policies.casil.modeling_casil as modeling
    from lerobot_casil.policies.casil.configuration_casil import CasILConfig

    seen = {}
    real = modeling.align_dataset

    def spy(*args, **kwargs):
        seen.update(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(modeling, "align_dataset", spy)
    make_casil(fetch_dataset, alignment_neighbours=0)
    assert seen["neighbours"] == 0
    with pytest.raises(ValueError, match="alignment_neighbours must be >= 0"):
        CasILConfig(device="cpu", alignment_neighbours=-1)


def test_low_level_size_grows_the_low_level_alone_and_survives_a_reload(fetch_dataset, tmp_path):
    """`low_level_n_layers` / `low_level_dim_feedforward` size the low level's transformer; the cognition
    generator keeps the shared `n_layers` / `dim_feedforward`, and the saved config builds the same sizes."""
    from lerobot.configs import PreTrainedConfig

    from lerobot_casil.policies.casil.configuration_casil import CasILConfig

    def sizes(policy):
        low = policy.low_level.body.encoder.layers
        gen = policy.generator.decoder.layers
        return (len(low), low[0].linear1.out_features), (len(gen), gen[0].linear1.out_features)

    policy, _ = make_casil(fetch_dataset, n_layers=2, dim_feedforward=64, low_level_n_layers=3,
                           low_level_dim_feedforward=96)
    assert sizes(policy) == ((3, 96), (2, 64))
    policy.config.save_pretrained(tmp_path)
    reloaded = PreTrainedConfig.from_pretrained(tmp_path)
    assert reloaded.low_level_size == (3, 96) and (reloaded.n_layers, reloaded.dim_feedforward) == (2, 64)
    default, _ = make_casil(fetch_dataset, n_layers=2, dim_feedforward=64)
    assert sizes(default) == ((2, 64), (2, 64))
    with pytest.raises(ValueError, match="low_level_n_layers must be >= 1"):
        CasILConfig(device="cpu", low_level_n_layers=0)
