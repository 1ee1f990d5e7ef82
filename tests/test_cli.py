"""End to end through LeRobot's own CLIs, in subprocesses, offline: train -> checkpoint -> resume -> eval."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def run(args, timeout=600):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    out = subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env)
    assert out.returncode == 0, f"{args[0]} failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


def train_args(fetch_dataset):
    return [
        f"--dataset.root={fetch_dataset}",
        "--dataset.repo_id=local/casil_fetch",
        "--batch_size=16",
        "--num_workers=0",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--wandb.enable=false",
        "--log_freq=10",
        "--save_freq=20",
        "--policy.type=casil",
        "--policy.text_encoder=hashing",
    ]


@pytest.fixture(scope="module")
def train_run(fetch_dataset, tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("train") / "casil"
    run([str(BIN / "lerobot-train"), f"--output_dir={out_dir}", "--steps=20", *train_args(fetch_dataset)])
    return out_dir


def test_two_runs_with_the_same_seed_give_identical_weights(train_run, fetch_dataset, tmp_path):
    from safetensors.torch import load_file

    run([str(BIN / "lerobot-train"), f"--output_dir={tmp_path / 'again'}", "--steps=20", *train_args(fetch_dataset)])
    first = load_file(train_run / "checkpoints" / "000020" / "pretrained_model" / "model.safetensors")
    again = load_file(tmp_path / "again" / "checkpoints" / "000020" / "pretrained_model" / "model.safetensors")
    assert first.keys() == again.keys()
    assert all((first[k] == again[k]).all() for k in first)  # bit-identical on CPU


def test_train_writes_a_complete_checkpoint(train_run):
    ckpt = train_run / "checkpoints" / "last" / "pretrained_model"
    for name in ("config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json"):
        assert (ckpt / name).is_file(), name
    config = json.loads((ckpt / "config.json").read_text())
    assert config["type"] == "casil"
    assert config["task_priors"]["Pick up the block and place it at the target."][0] == "Move the gripper above the block."


def test_resume_continues_from_the_checkpoint(train_run):
    cfg = train_run / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    out = run([str(BIN / "lerobot-train"), f"--config_path={cfg}", "--resume=true", "--steps=40"])
    assert (train_run / "checkpoints" / "000040").is_dir(), out.stderr[-2000:]
    assert "step:30" in out.stderr + out.stdout or "step:40" in out.stderr + out.stdout


def test_eval_reports_a_success_rate(train_run, tmp_path):
    ckpt = train_run / "checkpoints" / "last" / "pretrained_model"
    run([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=casil_fetch", "--eval.n_episodes=2",
         "--eval.batch_size=2", "--policy.device=cpu", f"--output_dir={tmp_path}"])
    info = json.loads((tmp_path / "eval_info.json").read_text())
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0
    assert info["overall"]["n_episodes"] == 2


@pytest.mark.parametrize("policy_type", ["bc", "hbc"])
def test_baseline_trains_resumes_and_evaluates_through_the_clis(policy_type, fetch_dataset, tmp_path):
    out_dir = tmp_path / policy_type
    config = REPO / "configs" / "policy" / f"{policy_type}.json"
    run([str(BIN / "lerobot-train"), f"--config_path={config}", f"--output_dir={out_dir}",
         f"--dataset.root={fetch_dataset}", "--dataset.repo_id=local/casil_fetch", "--steps=10", "--save_freq=10",
         "--log_freq=5", "--batch_size=8"])
    ckpt = out_dir / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["type"] == policy_type
    run([str(BIN / "lerobot-train"), f"--config_path={ckpt / 'train_config.json'}", "--resume=true", "--steps=20"])
    assert (out_dir / "checkpoints" / "000020").is_dir()
    eval_dir = tmp_path / "eval"
    run([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=casil_fetch", "--eval.n_episodes=2",
         "--eval.batch_size=2", "--policy.device=cpu", f"--output_dir={eval_dir}"])
    assert json.loads((eval_dir / "eval_info.json").read_text())["overall"]["n_episodes"] == 2


@pytest.mark.parametrize("env_name", ["kitchen", "maze"])
def test_lerobot_eval_runs_a_trained_policy_on_every_benchmark_env(env_name, tmp_path):
    from conftest import make_any, train_steps
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_casil.collect import collect

    root = tmp_path / "data"
    collect(env_name, 2, root, f"local/casil_{env_name}", seed=3, progress=False)
    policy, meta = make_any("bc", root, history_length=4)
    train_steps(policy, meta, root, steps=3, batch_size=8)
    ckpt = tmp_path / "ckpt"
    policy.save_pretrained(ckpt)
    for processor in make_pre_post_processors(policy.config, dataset_stats=meta.stats):
        processor.save_pretrained(ckpt)
    run([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", f"--env.type=casil_{env_name}", "--env.episode_length=20",
         "--eval.n_episodes=2", "--eval.batch_size=2", "--policy.device=cpu", f"--output_dir={tmp_path / 'eval'}"])
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0
