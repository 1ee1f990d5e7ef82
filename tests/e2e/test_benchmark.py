"""The benchmark command end to end on a tiny grid (real lerobot-train / lerobot-eval), and its resumability."""

import json

import lerobot_casil.bench.benchmark as bench
from lerobot_casil.bench.runs import EVAL_PERTURBATION


def test_tiny_grid_writes_tables_and_resumes(tmp_path, monkeypatch, capsys):
    args = ["--methods", "bc", "--envs", "maze", "--demos", "2", "--seeds", "1", "--steps", "2",
            "--eval-episodes", "2", "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out")]
    bench.main(args)
    result = json.loads((tmp_path / "out" / "results.json").read_text())
    (row,) = result["rows"]
    assert (row["method"], row["env"], row["demos"], row["seeds"]) == ("bc", "maze", 2, 1)
    assert 0.0 <= row["success_mean"] <= 1.0 and 0.0 <= row["subtasks_mean"] <= 4.0
    table = (tmp_path / "out" / "results.md").read_text()
    assert "| BC |" in table
    assert (tmp_path / "out" / "success_vs_demos.png").stat().st_size > 0

    # A second run finds the finished cell and trains nothing.
    calls = []
    monkeypatch.setattr(bench, "run_cli", lambda cmd, log, tag, **kw: calls.append(cmd))
    bench.main(args)
    assert calls == []
    assert json.loads((tmp_path / "out" / "results.json").read_text())["rows"] == result["rows"]


def test_camera_cells_train_and_evaluate_on_the_recorded_observations(tmp_path):
    """`--observations camera --perturb`: a video + robot-state dataset, evaluated by lerobot-eval on the same
    observation preset under perturbation (lerobot-eval refuses a policy whose inputs the env does not give)."""
    args = ["--methods", "bc", "--envs", "fetch", "--demos", "2", "--seeds", "1", "--steps", "2",
            "--eval-episodes", "2", "--observations", "camera", "--image-size", "32", "--perturb",
            "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out")]
    bench.main(args)
    info = json.loads((tmp_path / "work" / "data" / "fetch_2_camera32" / "meta" / "info.json").read_text())
    assert info["features"]["observation.image"]["dtype"] == "video"
    assert "observation.environment_state" not in info["features"]
    (cell,) = (tmp_path / "work" / "cells").glob("*.json")
    assert cell.name.endswith("__camera32__perturbed.json")
    result = json.loads((tmp_path / "out" / "results.json").read_text())
    assert result["observations"] == "camera" and result["perturbation"]["push_prob"] > 0
    eval_log = next((tmp_path / "work" / "evals").glob("*.log")).read_text()
    assert "'obs_type': 'pixels_robot_state'" in eval_log and "'image_size': 32" in eval_log
    assert f"'push_prob': {EVAL_PERTURBATION['push_prob']}" in eval_log
    (row,) = result["rows"]
    assert row["train_peak_rss_mb"] > 100  # a torch process; the kernel's figure for that child alone
    assert "samples/s" in (tmp_path / "out" / "results.md").read_text()


def test_option_gail_cells_start_from_the_hbc_training_and_keep_a_curve(tmp_path):
    args = ["--methods", "option_gail", "--envs", "fetch", "--demos", "2", "--seeds", "1", "--steps", "2",
            "--eval-episodes", "2", "--option-gail-env-steps", "100", "--work", str(tmp_path / "work"),
            "--out", str(tmp_path / "out")]
    bench.main(args)
    (cell,) = (tmp_path / "work" / "cells").glob("*.json")
    assert cell.name.endswith("__100envsteps.json")
    result = json.loads(cell.read_text())
    assert result["env_steps"] >= 100 and result["option_gail_s"] > 0
    assert [c["env_steps"] for c in result["curve"]][0] == 0 and result["curve"][-1]["env_steps"] == result["env_steps"]
    assert result["success"] == result["curve"][-1]["success"]  # the last checkpoint is the cell's score
    assert "| Option-GAIL |" in (tmp_path / "out" / "results.md").read_text()
