"""The Hub model card and the pushed checkpoint layout, offline: the card is built and checked here, the upload
is intercepted, and the uploaded folder loads with from_pretrained."""

import json
import logging
import shutil
from types import SimpleNamespace

import numpy as np
import pytest
from support.policies import make_casil, rollout

from lerobot_casil.alignment import DEFAULT_ALIGNER
from lerobot_casil.policies.casil.model_card import ALIGNMENT_SUMMARY_FILENAME
from lerobot_casil.cli.card import main as casil_card


@pytest.fixture(scope="module")
def policy_and_meta(fetch_dataset):
    return make_casil(fetch_dataset)


def _train_config(policy, meta, tmp_path):
    from lerobot.configs.default import DatasetConfig
    from lerobot.configs.train import TrainPipelineConfig

    return TrainPipelineConfig(dataset=DatasetConfig(repo_id=meta.repo_id, root=str(meta.root)),
                               policy=policy.config, output_dir=tmp_path / "train", steps=1500, batch_size=32)


def test_card_lists_priors_alignment_and_steering_and_skips_validation_offline(policy_and_meta, tmp_path, caplog):
    policy, meta = policy_and_meta
    with caplog.at_level(logging.WARNING):
        card = policy.generate_model_card(meta.repo_id, "casil", None, None, cfg=_train_config(policy, meta, tmp_path),
                                          dataset_meta=meta)
    text = str(card)
    task, skills = next(iter(policy.config.task_priors.items()))
    assert task in text and all(f"{k + 1}. {s}" in text for k, s in enumerate(skills))
    assert f"Aligner: `{DEFAULT_ALIGNER}`" in text and "per-frame skill accuracy" in text  # fetch demos have true phases
    assert "set_skill" in text and "--steps=1500" in text
    assert "Not evaluated in this card yet" in text
    assert card.data.library_name == "lerobot" and "casil" in card.data.tags
    assert "not validated" in caplog.text  # HF_HUB_OFFLINE=1: validation is skipped with a warning


def test_push_to_hub_uploads_a_folder_that_from_pretrained_loads(policy_and_meta, tmp_path, monkeypatch):
    """`lerobot-train --policy.push_to_hub=true` calls push_model_to_hub; the Hub calls are intercepted."""
    import huggingface_hub

    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy

    policy, meta = policy_and_meta
    uploaded = tmp_path / "uploaded"

    class FakeApi:
        def create_repo(self, repo_id, **kwargs):
            return SimpleNamespace(repo_id=repo_id)

        def upload_folder(self, repo_id, folder_path, allow_patterns, **kwargs):
            shutil.copytree(folder_path, uploaded)
            assert "*.safetensors" in allow_patterns and "*.md" in allow_patterns
            return SimpleNamespace(repo_url=SimpleNamespace(url=f"https://huggingface.co/{repo_id}"))

    monkeypatch.setattr("lerobot.policies.pretrained.HfApi", FakeApi)
    assert huggingface_hub.HfApi is not FakeApi  # only LeRobot's reference is patched
    policy.config.repo_id = "someone/casil_fetch"
    try:
        policy.push_model_to_hub(_train_config(policy, meta, tmp_path), dataset_meta=meta)
    finally:
        policy.config.repo_id = None
    names = {p.name for p in uploaded.iterdir()}
    assert {"README.md", "config.json", "model.safetensors", "train_config.json", ALIGNMENT_SUMMARY_FILENAME} <= names
    assert "someone/casil_fetch" in (uploaded / "README.md").read_text()
    reloaded = CasILPolicy.from_pretrained(uploaded)
    expected, _ = rollout(policy, meta.stats, steps=15)
    actions, _ = rollout(reloaded, meta.stats, steps=15)
    np.testing.assert_array_equal(actions, expected)


def test_casil_card_adds_the_eval_table_to_a_saved_checkpoint(policy_and_meta, tmp_path):
    policy, _ = policy_and_meta
    ckpt = tmp_path / "pretrained_model"
    policy.save_pretrained(ckpt)
    eval_dir = tmp_path / "eval_fetch"
    eval_dir.mkdir()
    (eval_dir / "eval_info.json").write_text(json.dumps({"overall": {"pc_success": 92.0, "avg_sum_reward": 1.5,
                                                                     "n_episodes": 50}}))
    casil_card([str(ckpt), "--eval-info", str(eval_dir / "eval_info.json")])
    text = (ckpt / "README.md").read_text()
    assert "| eval_fetch | 50 | 92.0 | 1.50 |" in text
    assert json.loads((ckpt / ALIGNMENT_SUMMARY_FILENAME).read_text())["aligner"] == DEFAULT_ALIGNER


def test_casil_card_on_a_folder_without_a_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="has no config.json"):
        casil_card([str(tmp_path)])
    (tmp_path / "ckpt").mkdir()
    with pytest.raises(SystemExit, match="no eval_info file"):
        (tmp_path / "ckpt" / "config.json").write_text(json.dumps({"type": "casil"}))
        casil_card([str(tmp_path / "ckpt"), "--eval-info", str(tmp_path / "missing.json")])
