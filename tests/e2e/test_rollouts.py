"""casil-rollout: videos with the active skill, per-episode skill-switch JSON, steering by command line."""

import json

import numpy as np
import pytest
from support.policies import make_casil, train_steps

from lerobot_casil.cli.rollout import main as casil_rollout
from lerobot_casil.bench.rollouts import overlay


def save_checkpoint(policy, meta, path):
    """Save `policy` as lerobot-train saves it: weights, config and pre/post-processors."""
    from lerobot.policies.factory import make_pre_post_processors

    policy.save_pretrained(path)
    for processor in make_pre_post_processors(policy.config, dataset_stats=meta.stats):
        processor.save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def checkpoint(fetch_dataset, tmp_path_factory):
    """A briefly trained CasIL checkpoint folder."""
    policy, meta = make_casil(fetch_dataset)
    train_steps(policy, meta, fetch_dataset, steps=150)
    path = save_checkpoint(policy, meta, tmp_path_factory.mktemp("ckpt") / "pretrained_model")
    return path, policy.config.task_priors[policy.tasks[0]]


def test_overlay_draws_the_caption_and_one_timeline_colour_per_skill():
    frame = np.zeros((64, 64, 3), np.uint8)
    out = overlay(frame, "Carry the block.", [0] * 10 + [1] * 10, total_steps=20, num_skills=4)
    assert out.shape[0] > 64 and out.shape[1] == 64
    bar = out[-2]  # a row of the timeline bar
    assert tuple(bar[5]) != tuple(bar[60]) and bar[5].any() and bar[60].any()  # two skills, two colours
    assert out[:10].any()  # the caption was drawn


def test_rollout_writes_videos_and_skill_switches(checkpoint, tmp_path):
    path, priors = checkpoint
    casil_rollout(["--policy.path", str(path), "--env", "fetch", "--episodes", "2", "--out", str(tmp_path),
                   "--video-size", "64"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["episodes"] == 2 and 0.0 <= summary["success_rate"] <= 1.0
    for i in range(2):
        record = json.loads((tmp_path / f"episode_{i}_skills.json").read_text())
        texts = [s["text"] for s in record["switches"]]
        assert record["switches"][0]["step"] == 0 and texts[0] == priors[0]
        assert all(t in priors for t in texts) and len(texts) >= 2
        import av

        with av.open(str(tmp_path / f"episode_{i}.mp4")) as video:
            assert sum(1 for _ in video.decode(video=0)) == record["steps"]


def test_rollout_follows_a_commanded_order_and_rejects_unknown_skills(checkpoint, tmp_path):
    path, priors = checkpoint
    casil_rollout(["--policy.path", str(path), "--env", "fetch", "--episodes", "1", "--out", str(tmp_path),
                   "--no-video", "--skill-order", "2", priors[0]])
    record = json.loads((tmp_path / "episode_0_skills.json").read_text())
    assert [s["text"] for s in record["switches"]][:2] == [priors[2], priors[0]]
    assert not list(tmp_path.glob("*.mp4"))
    # The commanded detour is not the prior's next slot: its first two choices (slot 2 first, slot 0 second)
    # are counted as off the prior; the decisions counted are the switches inside the prior's length.
    assert record["decisions"] == sum(s["chain_position"] < len(priors) for s in record["switches"]) >= 2
    assert record["next_slot_decisions"] <= record["decisions"] - 2
    assert record["on_track_decisions"] == 0  # fetch counts no subtasks, so no choice is known to be on track
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert (summary["decisions"], summary["next_slot_decisions"]) == (record["decisions"], record["next_slot_decisions"])
    with pytest.raises(SystemExit, match="--order is for kitchen"):
        casil_rollout(["--policy.path", str(path), "--env", "fetch", "--out", str(tmp_path / "o"), "--order", "0123"])
    with pytest.raises(ValueError, match="Unknown skill 'Dance.'.*Known skills"):
        casil_rollout(["--policy.path", str(path), "--env", "fetch", "--out", str(tmp_path / "x"),
                       "--skill-order", "Dance."])
    with pytest.raises(SystemExit, match="has no config.json"):
        casil_rollout(["--policy.path", str(tmp_path), "--env", "fetch", "--out", str(tmp_path / "y")])
    with pytest.raises(SystemExit, match="task .* is not one this policy was trained on"):
        casil_rollout(["--policy.path", str(path), "--env", "maze", "--out", str(tmp_path / "z")])


def test_rollout_episode_length_sets_the_env_step_limit(checkpoint, tmp_path):
    path, _ = checkpoint
    casil_rollout(["--policy.path", str(path), "--env", "fetch", "--episodes", "1", "--out", str(tmp_path),
                   "--no-video", "--episode-length", "7"])
    record = json.loads((tmp_path / "episode_0_skills.json").read_text())
    assert record["steps"] <= 7


def test_skill_report_scores_the_generator_on_held_out_demos(checkpoint, tmp_path):
    from benchmarks.skill_report import main as skill_report

    path, priors = checkpoint
    casil_rollout(["--policy.path", str(path), "--env", "fetch", "--episodes", "2", "--out", str(tmp_path / "r"),
                   "--no-video"])
    skill_report(["--policy.path", str(path), "--env", "fetch", "--held-out", "3", "--rollouts", str(tmp_path / "r"),
                  "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out")])
    result = json.loads((tmp_path / "out" / "skills.json").read_text())
    matrix = np.array(result["confusion"])
    assert matrix.shape == (len(priors), len(priors)) and matrix.sum() > 50
    assert result["frame_accuracy"] > 1.5 / len(priors)  # a 150-step generator already beats chance (1/K)
    assert result["rollouts"] == 2
    assert (tmp_path / "out" / "confusion.png").stat().st_size > 0 and (tmp_path / "out" / "timelines.png").exists()


def test_steering_report_marks_the_orders_the_demos_show(tmp_path, monkeypatch):
    """A CasIL trained on kitchen demos in two orders: the report runs every commanded order and says which of
    them the demos showed (plumbing only: 10 training steps, 1 short episode per order)."""

    from lerobot_casil.bench.collect import collect

    from benchmarks.steering_report import main as steering_report

    root = tmp_path / "kitchen_orders"
    collect("kitchen", 2, root, "local/kitchen_orders", orders=[[0, 1, 2, 3], [1, 0, 2, 3]], episode_length=360,
            progress=False)
    policy, meta = make_casil(root)
    assert len(policy.tasks) == 2
    train_steps(policy, meta, root, steps=10, batch_size=8)
    path = save_checkpoint(policy, meta, tmp_path / "pretrained_model")
    steering_report(["--policy.path", str(path), "--episodes", "1", "--episode-length", "5",
                     "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out")])
    rows = {r["order_name"]: r for r in json.loads((tmp_path / "out" / "steering.json").read_text())["rows"]}
    assert {name for name, r in rows.items() if r["in_demos"]} == {"generator", "demo order", "kettle first"}
    assert all(r["episodes"] == 1 and r["subtask_counts"] == {} for r in rows.values())  # 5 steps: nothing done
    assert "| light first | [2, 0, 1, 3] | no |" in (tmp_path / "out" / "steering.md").read_text()


def test_rollout_termination_threshold_overrides_the_checkpoints(checkpoint, tmp_path):
    """A threshold above any predicted remaining duration ends every skill after one step: the K skills of
    the chain then start at steps 0, 1, ..., K-1, and the last one runs to the episode's end."""
    path, priors = checkpoint
    casil_rollout(["--policy.path", str(path), "--env", "fetch", "--episodes", "1", "--out", str(tmp_path),
                   "--no-video", "--termination-threshold", "1e9"])
    record = json.loads((tmp_path / "episode_0_skills.json").read_text())
    assert [s["step"] for s in record["switches"]] == list(range(len(priors)))
    assert [s["chain_position"] for s in record["switches"]] == list(range(len(priors)))
    assert record["steps"] > len(priors)
    assert json.loads((tmp_path / "summary.json").read_text())["termination_threshold"] == 1e9
    with pytest.raises(SystemExit, match="--termination-threshold must be >= 0"):
        casil_rollout(["--policy.path", str(path), "--env", "fetch", "--out", str(tmp_path / "x"),
                       "--termination-threshold", "-1"])


def test_rollout_stall_patience_reaches_the_policy(checkpoint, tmp_path):
    path, _ = checkpoint
    casil_rollout(["--policy.path", str(path), "--env", "fetch", "--episodes", "1", "--out", str(tmp_path),
                   "--no-video", "--stall-patience", "0.1"])
    assert json.loads((tmp_path / "summary.json").read_text())["stall_patience"] == 0.1
    with pytest.raises(SystemExit, match="--stall-patience must be >= 0"):
        casil_rollout(["--policy.path", str(path), "--env", "fetch", "--out", str(tmp_path / "x"),
                       "--stall-patience", "-1"])


def test_rollout_perturbation_reaches_the_env(checkpoint, tmp_path, monkeypatch):
    """--action-noise / --push-prob perturb the env as the benchmark's --perturb does (every applied action goes
    through the env's `perturb` with those settings), and the summary records them."""
    from lerobot_casil.bench.envs import base

    seen, perturb = [], base.BenchmarkEnv.perturb

    def recording(self, action, pushed_dims):
        seen.append((self.action_noise, self.push_prob))
        return perturb(self, action, pushed_dims)

    monkeypatch.setattr(base.BenchmarkEnv, "perturb", recording)
    path, _ = checkpoint
    casil_rollout(["--policy.path", str(path), "--env", "fetch", "--episodes", "1", "--out", str(tmp_path / "pushed"),
                   "--no-video", "--episode-length", "30", "--push-prob", "1", "--action-noise", "0.5"])
    assert len(seen) == 30 and set(seen) == {(0.5, 1.0)}
    assert json.loads((tmp_path / "pushed" / "summary.json").read_text())["push_prob"] == 1.0
    with pytest.raises(ValueError, match="push_prob"):
        casil_rollout(["--policy.path", str(path), "--env", "fetch", "--out", str(tmp_path / "x"), "--push-prob", "2"])
