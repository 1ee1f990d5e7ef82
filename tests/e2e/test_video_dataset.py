"""The data LeRobot users have: a camera stored as MP4 video plus the robot's own state, no object state.

`casil-collect --images --videos --robot-state-only` -> `casil-annotate` (the default aligner) ->
`lerobot-train` (the history windows' frames decoded once from the video) -> `lerobot-eval` on the env's camera +
robot-state observations (`--env.obs_type=pixels_robot_state`), in subprocesses as a user runs them."""

import json

import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
from support.cli import run

from lerobot_casil.alignment.subtasks import read_subtask_rows
from lerobot_casil.bench.envs.fetch import FETCH_PRIORS



@pytest.fixture(scope="module")
def video_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "fetch_video"
    run("casil-collect", "--env=fetch", "--num-episodes=3", f"--root={root}", "--images", "--videos",
        "--image-size=32", "--robot-state-only")
    return root


def test_casil_collect_writes_a_video_camera_and_only_the_robot_state(video_dataset, tmp_path, capsys):
    from lerobot_casil.cli.collect import main as casil_collect

    meta = LeRobotDatasetMetadata("local/casil_fetch", root=video_dataset)
    assert meta.features["observation.image"]["dtype"] == "video" and meta.video_keys == ["observation.image"]
    assert "observation.environment_state" not in meta.features
    assert list((video_dataset / "videos").rglob("*.mp4"))
    with pytest.raises(SystemExit) as refused:
        casil_collect(["--env=fetch", "--num-episodes=1", f"--root={tmp_path / 'x'}", "--videos"])
    assert refused.value.code != 0 and "--images" in capsys.readouterr().err and not (tmp_path / "x").exists()


def test_history_windows_from_a_video_equal_lerobots_windows(video_dataset):
    """The in-memory windows (every video frame decoded once, episode by episode) are exactly the windows
    LeRobot's delta_timestamps path decodes for each sample."""
    import dataclasses

    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors
    from support.policies import make_casil

    policy, meta = make_casil(video_dataset)
    slow_config = dataclasses.replace(policy.config, history_from_memory=False)
    windows = LeRobotDataset("local/casil_fetch", root=video_dataset,
                             delta_timestamps=resolve_delta_timestamps(slow_config, meta))
    frames = LeRobotDataset("local/casil_fetch", root=video_dataset)
    pre, _ = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    starts = [int(s) for s in meta.episodes["dataset_from_index"]]
    indices = [0, 2, starts[1], starts[1] + 9, starts[2] + 5, meta.total_frames - 1]
    collate = torch.utils.data.default_collate
    slow = pre(collate([windows[i] for i in indices]))
    fast = policy._frames.with_history(pre(collate([frames[i] for i in indices])))
    for key in ("observation.image", "observation.state", "action"):
        assert torch.equal(fast[key], slow[key]), (key, (fast[key] - slow[key]).abs().max())
        assert torch.equal(fast[f"{key}_is_pad"], slow[f"{key}_is_pad"]), key


def test_annotate_train_and_evaluate_on_a_video_dataset(video_dataset, tmp_path):
    run("casil-annotate", f"--root={video_dataset}", f"--report-dir={tmp_path / 'report'}")
    meta = LeRobotDatasetMetadata("local/casil_fetch", root=video_dataset)
    rows = read_subtask_rows(video_dataset, meta.features)
    assert sorted(rows) == [0, 1, 2] and all([s for _, s in r] == FETCH_PRIORS for r in rows.values())

    out_dir = tmp_path / "train"
    run("lerobot-train", f"--dataset.root={video_dataset}", "--dataset.repo_id=local/casil_fetch",
        "--policy.type=casil", "--policy.text_encoder=hashing", "--policy.aligner=annotations", "--steps=4",
        "--batch_size=8", "--num_workers=0", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--wandb.enable=false", "--save_freq=4", f"--output_dir={out_dir}")
    ckpt = out_dir / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((ckpt / "config.json").read_text())
    assert sorted(config["input_features"]) == ["observation.image", "observation.state"]

    eval_dir = tmp_path / "eval"
    run("lerobot-eval", f"--policy.path={ckpt}", "--env.type=casil_fetch", "--env.obs_type=pixels_robot_state",
        "--env.image_size=32", "--eval.n_episodes=2", "--eval.batch_size=2", "--policy.device=cpu",
        f"--output_dir={eval_dir}")
    overall = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
    assert overall["n_episodes"] == 2 and 0.0 <= overall["pc_success"] <= 100.0
