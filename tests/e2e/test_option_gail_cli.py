"""Option-GAIL end to end: an H-BC checkpoint from lerobot-train, a few hundred env steps of casil-option-gail on
fetch, lerobot-eval on the result, and --resume continuing the step count."""

import json
import os
import subprocess
import sys
from pathlib import Path

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def run(cmd: list[str]) -> str:
    out = subprocess.run(cmd, env=ENV, capture_output=True, text=True, cwd=Path(__file__).resolve().parents[2])
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out.stdout + out.stderr


def test_option_gail_runs_through_the_cli_evaluates_and_resumes(fetch_dataset, tmp_path):
    run([str(BIN / "lerobot-train"), "--config_path=configs/policy/hbc.json", f"--dataset.root={fetch_dataset}",
         "--dataset.repo_id=local/casil_fetch", f"--output_dir={tmp_path / 'hbc'}", "--steps=20", "--save_freq=20",
         "--policy.text_encoder=hashing", "--policy.device=cpu", "--policy.push_to_hub=false", "--num_workers=0",
         "--env_eval_freq=0", "--wandb.enable=false"])  # fmt: skip
    out_dir = tmp_path / "gail"
    gail = [str(BIN / "casil-option-gail"), f"--policy.path={tmp_path / 'hbc/checkpoints/last/pretrained_model'}",
            "--env.type=casil_fetch", "--env.push_prob=0.02", "--num-envs=4", "--steps-per-iteration=150",
            "--save-every=150", f"--output_dir={out_dir}"]  # fmt: skip
    log = run([*gail, "--env-steps=300"])  # the demos: the dataset of the checkpoint's train_config.json
    assert "12 demo episodes" in log and "iteration 2:" in log
    first = [json.loads(line) for line in (out_dir / "progress.jsonl").read_text().splitlines()]
    assert first[-1]["env_steps"] >= 300 and first[0]["critic_only"] and 0.0 <= first[-1]["sampled_success"] <= 1.0
    last = out_dir / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((last / "config.json").read_text())["type"] == "hbc"

    run([str(BIN / "lerobot-eval"), f"--policy.path={last}", "--env.type=casil_fetch", "--eval.n_episodes=2",
         "--eval.batch_size=2", "--policy.device=cpu", f"--output_dir={tmp_path / 'eval'}"])  # fmt: skip
    assert json.loads((tmp_path / "eval" / "eval_info.json").read_text())["overall"]["n_episodes"] == 2

    log = run([*gail, "--env-steps=450", "--resume"])
    assert f"{first[-1]['env_steps']}/450 env steps done" in log
    lines = [json.loads(line) for line in (out_dir / "progress.jsonl").read_text().splitlines()]
    assert [x["iteration"] for x in lines] == list(range(1, len(lines) + 1)) and len(lines) > len(first)
    assert lines[-1]["env_steps"] >= 450 and lines[-1]["wall_s"] > first[-1]["wall_s"]
