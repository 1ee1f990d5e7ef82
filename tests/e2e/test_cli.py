"""End to end through LeRobot's own CLIs, in subprocesses, offline: train -> checkpoint -> resume -> eval."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[2]


def run(args, timeout=600):
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    out = subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env)
    assert out.returncode == 0, f"{args[0]} failed:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


def run_ranks(args, log_path: Path, timeout=240) -> str:
    """`run` for a multi-process launch; returns its output. PyTorch's gloo backend can deadlock while the
    process group is torn down after LeRobot's training loop has returned (the rank's main thread holds the GIL
    in ProcessGroupGloo's destructor while a gloo worker thread waits for it to free a barrier's tensors). A
    launch still running `timeout` s after it logged "End of training" is therefore ended (the whole process
    group) and counted as finished; one that never got there fails."""
    import signal

    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"}
    with log_path.open("w") as f:
        proc = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True)
        try:
            returncode = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            log = log_path.read_text(errors="replace")
            assert log.count("End of training") >= 1, f"{args[0]} hung before the end of training:\n{log[-4000:]}"
            return log
    log = log_path.read_text(errors="replace")
    assert returncode == 0, f"{args[0]} failed:\n{log[-4000:]}"
    return log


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


def test_resume_within_an_epoch_is_bit_exact(fetch_dataset, tmp_path):
    """A run stopped at step 5 and resumed reaches step 10 with exactly the weights of an uninterrupted run:
    weights, optimizer, scheduler and data order all come back from the checkpoint.

    Two deviations of LeRobot 0.6.1's loop (not of the policy) are kept out, and documented in the README:
    dropout (and every other random per-sample choice) is off, because the loop restores the global RNG
    *before* the DataLoader iterator draws its base seed from it, so a resumed run's random stream is one draw ahead (dropout masks differ; weights then differ
    ~1e-3 after a few steps); and the stop is inside the first epoch, because in a later epoch accelerate's
    DataLoaderShard.__iter__ calls set_epoch(0), overriding the epoch LeRobot restored, so the rest of that
    epoch replays epoch 0's sample order."""
    from safetensors.torch import load_file

    whole = tmp_path / "whole"
    # Every random per-sample choice of training off (dropout, chain dropout, the termination overshoot's pick).
    deterministic = ["--policy.dropout=0", "--policy.chain_dropout=0", "--policy.termination_overshoot=0",
                     "--save_freq=5"]
    run([str(BIN / "lerobot-train"), f"--output_dir={whole}", "--steps=10", *train_args(fetch_dataset), *deterministic])
    # The interrupted run: the same folder as it was after step 5 (its last checkpoint 000005).
    resumed = tmp_path / "resumed"
    shutil.copytree(whole, resumed, symlinks=True)
    shutil.rmtree(resumed / "checkpoints" / "000010")
    (resumed / "checkpoints" / "last").unlink()
    (resumed / "checkpoints" / "last").symlink_to("000005")
    cfg = resumed / "checkpoints" / "000005" / "pretrained_model" / "train_config.json"
    cfg.write_text(json.dumps({**json.loads(cfg.read_text()), "output_dir": str(resumed)}))
    out = run([str(BIN / "lerobot-train"), f"--config_path={cfg}", "--resume=true"])
    assert "Resuming data order at epoch 0, sample 80" in out.stdout + out.stderr
    a = load_file(whole / "checkpoints" / "000010" / "pretrained_model" / "model.safetensors")
    b = load_file(resumed / "checkpoints" / "000010" / "pretrained_model" / "model.safetensors")
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)


def test_two_process_training_through_accelerate(fetch_dataset, tmp_path):
    """LeRobot's multi-process path (accelerate + DistributedDataParallel, here over gloo on the CPU) trains
    CasIL: two ranks of batch 8, one checkpoint written by the main process, a falling loss."""
    import re

    from lerobot_casil.policies.casil.modeling_casil import CasILPolicy

    out_dir = tmp_path / "ddp"
    launch = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
              "--mixed_precision", "no", "--dynamo_backend", "no", str(BIN / "lerobot-train")]  # fmt: skip
    args = [a for a in train_args(fetch_dataset) if not a.startswith(("--batch_size", "--log_freq"))]
    log = run_ranks([*launch, f"--output_dir={out_dir}", "--steps=20", "--batch_size=8", "--log_freq=5", *args],
                    tmp_path / "ddp.log")
    assert "Effective batch size: 8 x 2 = 16" in log
    losses = [float(v) for v in re.findall(r"step:\S+ .*? loss:([0-9.]+)", log)]
    assert len(losses) == 4 and losses[-1] < losses[0], losses
    assert sorted(p.name for p in (out_dir / "checkpoints").iterdir()) == ["000020", "last"]
    policy = CasILPolicy.from_pretrained(out_dir / "checkpoints" / "last" / "pretrained_model")
    assert all(p.isfinite().all() for p in policy.parameters())


def test_train_writes_a_complete_checkpoint(train_run):
    ckpt = train_run / "checkpoints" / "last" / "pretrained_model"
    for name in ("config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json"):
        assert (ckpt / name).is_file(), name
    config = json.loads((ckpt / "config.json").read_text())
    assert config["type"] == "casil"
    assert config["task_priors"]["Pick up the block and place it at the target."][0] == "Move the gripper above the block."


def test_eval_reports_a_success_rate(train_run, tmp_path):
    ckpt = train_run / "checkpoints" / "last" / "pretrained_model"
    run([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=casil_fetch", "--eval.n_episodes=2",
         "--eval.batch_size=2", "--policy.device=cpu", f"--output_dir={tmp_path}"])
    info = json.loads((tmp_path / "eval_info.json").read_text())
    assert 0.0 <= info["overall"]["pc_success"] <= 100.0
    assert info["overall"]["n_episodes"] == 2


def test_evaluation_without_videos_scores_the_same_episodes(train_run, tmp_path):
    """The benchmark's video-free lerobot-eval (one in-process batch, recording on so nothing is rendered)
    runs the same seeded episodes as LeRobot's default batches with videos: the same rewards and successes,
    and it leaves no videos or recordings behind."""
    from lerobot_casil.bench.runs import evaluate

    ckpt = train_run / "checkpoints" / "last" / "pretrained_model"
    with_videos = evaluate(ckpt, "fetch", 2, 1000, tmp_path / "videos", "test", videos=True)
    without = evaluate(ckpt, "fetch", 2, 1000, tmp_path / "plain", "test", videos=False)
    for key in ("avg_sum_reward", "avg_max_reward", "pc_success", "n_episodes"):
        assert without[key] == with_videos[key], key
    assert any((tmp_path / "videos" / "videos").rglob("*.mp4"))
    assert sorted(p.name for p in (tmp_path / "plain").iterdir()) == ["eval_info.json"]


@pytest.mark.parametrize("policy_type", ["hbc"])
def test_baseline_trains_and_resumes_through_the_cli(policy_type, fetch_dataset, tmp_path):
    """H-BC's config file trains and resumes as a user runs it. (BC's lerobot-train, its --resume=true after an
    interruption and lerobot-eval of both baselines' checkpoints: the benchmark tests, tests/e2e/test_benchmark.py.)"""
    out_dir = tmp_path / policy_type
    config = REPO / "configs" / "policy" / f"{policy_type}.json"
    run([str(BIN / "lerobot-train"), f"--config_path={config}", f"--output_dir={out_dir}",
         f"--dataset.root={fetch_dataset}", "--dataset.repo_id=local/casil_fetch", "--steps=10", "--save_freq=10",
         "--log_freq=5", "--batch_size=8"])
    ckpt = out_dir / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((ckpt / "config.json").read_text())["type"] == policy_type
    out = run([str(BIN / "lerobot-train"), f"--config_path={ckpt / 'train_config.json'}", "--resume=true",
               "--steps=20"])
    assert (out_dir / "checkpoints" / "000020").is_dir()
    assert "step:20" in out.stdout + out.stderr and "step:5 " not in out.stdout + out.stderr  # continued, not restarted


@pytest.mark.parametrize("env_name", ["kitchen", "maze"])
def test_lerobot_eval_runs_a_trained_policy_on_every_benchmark_env(env_name, tmp_path):
    from support.policies import make_any, train_steps
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_casil.bench.collect import collect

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
