"""The benchmark command end to end on a tiny grid (real lerobot-train / lerobot-eval), and its resumability."""

import json

import lerobot_casil.bench.benchmark as bench


def test_tiny_grid_writes_tables_and_resumes(tmp_path, monkeypatch, capsys):
    args = ["--methods", "bc", "--envs", "maze", "--demos", "2", "--seeds", "1", "--steps", "2",
            "--eval-episodes", "2", "--work", str(tmp_path / "work"), "--out", str(tmp_path / "out")]
    bench.main(args)
    result = json.loads((tmp_path / "out" / "results.json").read_text())
    (row,) = result["rows"]
    assert (row["method"], row["env"], row["demos"], row["seeds"]) == ("bc", "maze", 2, 1)
    assert 0.0 <= row["success_mean"] <= 1.0 and 0.0 <= row["subtasks_mean"] <= 4.0
    table = (tmp_path / "out" / "results.md").read_text()
    assert "| BC |" in table and "| Option-GAIL | not run |" in table
    assert (tmp_path / "out" / "success_vs_demos.png").stat().st_size > 0

    # A second run finds the finished cell and trains nothing.
    calls = []
    monkeypatch.setattr(bench, "run_cli", lambda cmd, log, tag: calls.append(cmd))
    bench.main(args)
    assert calls == []
    assert json.loads((tmp_path / "out" / "results.json").read_text())["rows"] == result["rows"]
