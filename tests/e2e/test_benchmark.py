"""The benchmark command end to end on tiny grids (real lerobot-train / lerobot-eval / casil-option-gail), its
resumability, and Option-GAIL's CLI resuming a run the benchmark started."""

import json
import shutil

import lerobot_casil.bench.benchmark as bench
import lerobot_casil.bench.runs as bench_runs
from lerobot_casil.bench.runs import EVAL_PERTURBATION
from support.cli import run


def record_cli_calls(monkeypatch) -> list[list[str]]:
    """Every CLI the benchmark runs from now on (still run), as argument lists."""
    calls = []
    real_run_cli = bench.run_cli

    def recording_run_cli(cmd, log, tag, **kw):
        calls.append([str(c) for c in cmd])
        return real_run_cli(cmd, log, tag, **kw)

    monkeypatch.setattr(bench, "run_cli", recording_run_cli)
    monkeypatch.setattr(bench_runs, "run_cli", recording_run_cli)  # lerobot-eval goes through runs.evaluate
    return calls


def test_camera_cell_trains_evaluates_on_the_recorded_observations_writes_tables_and_resumes(tmp_path, monkeypatch):
    """`--observations camera --perturb`: a video + robot-state dataset, evaluated by lerobot-eval on the same
    observation preset under perturbation (lerobot-eval refuses a policy whose inputs the env does not give);
    the tables and the plot are written, and a second run finds the finished cell and trains nothing."""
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
    assert (row["method"], row["env"], row["demos"], row["seeds"]) == ("bc", "fetch", 2, 1)
    assert 0.0 <= row["success_mean"] <= 1.0
    assert row["train_peak_rss_mb"] > 100  # a torch process; the kernel's figure for that child alone
    table = (tmp_path / "out" / "results.md").read_text()
    assert "| BC |" in table and "samples/s" in table
    assert (tmp_path / "out" / "success_vs_demos.png").stat().st_size > 0

    calls = []
    monkeypatch.setattr(bench, "run_cli", lambda cmd, log, tag, **kw: calls.append(cmd))
    bench.main(args)
    assert calls == []
    assert json.loads((tmp_path / "out" / "results.json").read_text())["rows"] == result["rows"]


def test_option_gail_cell_starts_from_the_hbc_training_keeps_a_curve_and_its_run_resumes(tmp_path, monkeypatch):
    """The option_gail cell: lerobot-train of H-BC, casil-option-gail in the evaluation env (the demos: the
    dataset of the checkpoint's train_config.json), lerobot-eval of the start and of every checkpoint. Then
    casil-option-gail --resume on that run continues its env-step count and its progress log, and the cell, rerun
    after an interruption, resumes that run instead of training again."""
    work = tmp_path / "work"
    args = ["--methods", "option_gail", "--envs", "fetch", "--demos", "2", "--seeds", "1", "--steps", "2",
            "--eval-episodes", "2", "--option-gail-env-steps", "100", "--keep-checkpoints", "--work", str(work),
            "--out", str(tmp_path / "out")]
    bench.main(args)
    (cell,) = (work / "cells").glob("*.json")
    assert cell.name.endswith("__100envsteps.json")
    result = json.loads(cell.read_text())
    assert result["env_steps"] >= 100 and result["option_gail_s"] > 0
    assert [c["env_steps"] for c in result["curve"]][0] == 0 and result["curve"][-1]["env_steps"] == result["env_steps"]
    assert result["success"] == result["curve"][-1]["success"]  # the last checkpoint is the cell's score
    assert "| Option-GAIL |" in (tmp_path / "out" / "results.md").read_text()

    name = cell.stem
    assert "2 demo episodes" in (work / "logs" / f"{name}.option_gail.log").read_text()
    out_dir = work / "runs" / bench.run_of_cell(name) / "option_gail"
    first = [json.loads(line) for line in (out_dir / "progress.jsonl").read_text().splitlines()]
    assert first[0]["critic_only"] and 0.0 <= first[-1]["sampled_success"] <= 1.0
    last = out_dir / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((last / "config.json").read_text())["type"] == "hbc"
    start = work / "runs" / bench.run_of_cell(name) / "checkpoints" / "last" / "pretrained_model"
    done = first[-1]["env_steps"]  # a batch of whole episodes can overshoot the 100 asked for
    log = run("casil-option-gail", f"--policy.path={start}", "--env.type=casil_fetch", "--steps-per-iteration=100",
              "--save-every=20", f"--output_dir={out_dir}", f"--env-steps={done + 100}", "--resume")  # the cell's settings
    assert f"{done}/{done + 100} env steps done" in log.stdout + log.stderr
    lines = [json.loads(line) for line in (out_dir / "progress.jsonl").read_text().splitlines()]
    assert [x["iteration"] for x in lines] == list(range(1, len(lines) + 1)) and len(lines) > len(first)
    assert lines[-1]["env_steps"] >= done + 100 and lines[-1]["wall_s"] > first[-1]["wall_s"]

    # The cell interrupted after its H-BC training (no cell file; the run folder and the scores are kept): a
    # rerun trains nothing, resumes Option-GAIL and scores only the checkpoints it has not scored yet.
    cell.unlink()
    scored = {p.name for p in (work / "evals").iterdir() if (p / "eval_info.json").is_file()}
    calls = record_cli_calls(monkeypatch)
    bench.main(args)
    programs = [c[0].rsplit("/", 1)[-1] for c in calls]
    assert "lerobot-train" not in programs
    assert [c for c in calls if c[0].endswith("casil-option-gail")][0][-1] == "--resume"
    new_checkpoints = [p.name for p in (out_dir / "checkpoints").iterdir() if p.name.isdigit()
                       and f"{name}__{p.name}" not in scored]  # fmt: skip
    assert programs.count("lerobot-eval") == len(new_checkpoints) >= 1
    resumed = json.loads(cell.read_text())
    assert resumed["env_steps"] == lines[-1]["env_steps"] and resumed["train_s"] == result["train_s"]
    assert [c["env_steps"] for c in resumed["curve"]][:len(result["curve"])] == [c["env_steps"] for c in result["curve"]]


def test_learning_curve_scores_every_checkpoint_and_an_interrupted_training_resumes(tmp_path, monkeypatch):
    """`--curve-every 1 --steps 2`: both checkpoints scored by lerobot-eval, the cell's score is the last
    one's, the curve table and plot are written. The same grid with more evaluation episodes is a new cell that
    scores the kept checkpoints and trains nothing. Then the training is cut after its first checkpoint: a rerun
    continues it with lerobot-train --resume (not from scratch) and scores only the new checkpoint."""
    import os

    work = tmp_path / "work"

    def grid(episodes: int) -> list[str]:
        return ["--methods", "bc", "--envs", "fetch", "--demos", "2", "--seeds", "1", "--steps", "2", "--curve-every",
                "1", "--eval-episodes", str(episodes), "--keep-checkpoints", "--work", str(work),
                "--out", str(tmp_path / "out")]  # fmt: skip

    args = grid(2)
    bench.main(args)
    (cell,) = (work / "cells").glob("*.json")
    assert cell.name.endswith("__curve1.json")
    result = json.loads(cell.read_text())
    assert [p["steps"] for p in result["training_curve"]] == [1, 2] and result["plateau_step"] in (1, 2)
    assert result["success"] == result["training_curve"][-1]["success"]
    assert "Learning curves" in (tmp_path / "out" / "results.md").read_text()
    assert (tmp_path / "out" / "learning_curves.png").stat().st_size > 0

    calls = record_cli_calls(monkeypatch)
    bench.main(grid(3))
    assert not [c for c in calls if c[0].endswith("lerobot-train")]
    evals = [c for c in calls if c[0].endswith("lerobot-eval")]
    assert len(evals) == 2 and all("--eval.n_episodes=3" in c for c in evals)
    wider = json.loads((work / "cells" / cell.name.replace("__2eval", "__3eval")).read_text())
    assert wider["eval_episodes"] == 3 and wider["train_s"] == result["train_s"]
    assert [p["steps"] for p in wider["training_curve"]] == [1, 2]

    name = cell.stem
    run_dir = work / "runs" / bench.run_of_cell(name)
    checkpoints = run_dir / "checkpoints"
    cell.unlink()
    (run_dir / bench.TRAINED).unlink()
    shutil.rmtree(checkpoints / "000002")
    shutil.rmtree(work / "evals" / f"{name}__000002")
    (checkpoints / "last").unlink()
    os.symlink("000001", checkpoints / "last")
    calls = record_cli_calls(monkeypatch)
    bench.main(args)
    (train,) = [c for c in calls if c[0].endswith("lerobot-train")]
    assert "--resume=true" in train
    evals = [c for c in calls if c[0].endswith("lerobot-eval")]
    assert len(evals) == 1 and any("000002" in a for a in evals[0])
    assert [p["steps"] for p in json.loads(cell.read_text())["training_curve"]] == [1, 2]
