"""The benchmark harness's small pieces: evaluation options, cell names and lerobot-train's rate lines."""

from types import SimpleNamespace

from lerobot_casil.bench.benchmark import cell_name, run_name, run_of_cell
from lerobot_casil.bench.runs import EVAL_PERTURBATION, eval_env_args, training_rates


def test_eval_env_args_match_the_recorded_observations():
    assert eval_env_args() == []
    assert eval_env_args(64) == ["--env.obs_type=pixels_robot_state", "--env.image_size=64"]
    perturbed = eval_env_args(None, perturbed=True)
    assert perturbed == [f"--env.{k}={v}" for k, v in EVAL_PERTURBATION.items()] and len(perturbed) == 2


def test_cell_names_keep_old_cells_and_separate_new_settings():
    base = dict(steps=1500, eval_episodes=50, observations="state", image_size=64, perturb=False, curve_every=0)
    assert cell_name("bc", "fetch", 50, 1000, SimpleNamespace(**base)) == "bc__fetch__50demos__seed1000__1500steps__50eval"
    names = {cell_name("bc", "fetch", 50, 1000, SimpleNamespace(**{**base, **change}))
             for change in ({}, {"perturb": True}, {"observations": "camera"}, {"observations": "camera", "image_size": 96},
                            {"observations": "camera", "perturb": True}, {"curve_every": 500})}
    assert len(names) == 6


def test_cells_that_differ_only_in_evaluation_episodes_share_one_training_run():
    base = dict(steps=1500, eval_episodes=50, observations="state", image_size=64, perturb=False, curve_every=3000)
    fifty, hundred = SimpleNamespace(**base), SimpleNamespace(**{**base, "eval_episodes": 100})
    assert cell_name("bc", "fetch", 50, 1000, fifty) != cell_name("bc", "fetch", 50, 1000, hundred)
    assert run_name("bc", "fetch", 50, 1000, fifty) == run_name("bc", "fetch", 50, 1000, hundred) \
        == "bc__fetch__50demos__seed1000__1500steps__curve3000"
    assert run_of_cell(cell_name("bc", "fetch", 50, 1000, hundred)) == run_name("bc", "fetch", 50, 1000, hundred)
    assert run_name("bc", "fetch", 50, 1001, fifty) != run_name("bc", "fetch", 50, 1000, fifty)


def test_training_rates_skip_the_first_window_and_take_medians():
    lines = [
        "INFO step:100 smpl:3K loss:0.5 updt_s:0.900 data_s:0.100 smp/s:32",  # start-up and compilation
        "INFO step:200 smpl:6K loss:0.4 updt_s:0.060 data_s:0.020 smp/s:400",
        "INFO step:300 smpl:9K loss:0.3 updt_s:0.050 data_s:0.010 smp/s:533",
        "INFO step:400 smpl:12K loss:0.3 updt_s:0.070 data_s:0.030 smp/s:320",
    ]
    rates = training_rates("\n".join(lines))
    assert rates["samples_per_s"] == 400
    assert abs(rates["data_share"] - 0.02 / 0.08) < 1e-9
    assert training_rates(lines[0]) == {}


def test_the_progress_line_reads_a_negative_loss():
    """A likelihood loss (action_loss=gmm) goes below zero; the progress line must show it, not the last
    positive value it saw."""
    from lerobot_casil.bench.runs import TRAIN_LOSS

    for logged in ("0.5", "-1.234"):
        assert TRAIN_LOSS.search(f"INFO step:200 smpl:6K loss:{logged} updt_s:0.060").group(1) == logged


def test_every_method_config_builds_its_policy_config():
    """Each benchmark method's `--config_path` exists and its policy fields build that policy type's config
    (a renamed field or a typo fails here, not an hour into a grid), with its `--policy.*` overrides; the size
    variants are the sizes they are named after."""
    import json
    from pathlib import Path

    from lerobot.configs import PreTrainedConfig

    import lerobot_casil  # noqa: F401  (registers the policy types)
    from lerobot_casil.bench.benchmark import METHODS

    repo = Path(__file__).resolve().parents[2]
    built = {}
    for method, (_, train_args) in METHODS.items():
        (path,) = [a.split("=", 1)[1] for a in train_args if a.startswith("--config_path=")]
        fields = dict(json.loads((repo / path).read_text())["policy"])
        for arg in train_args:  # the method's own `--policy.<field>=<value>` overrides, on top of its config
            if arg.startswith("--policy."):
                name, value = arg.removeprefix("--policy.").split("=", 1)
                try:
                    fields[name] = json.loads(value)
                except json.JSONDecodeError:
                    fields[name] = value
        built[method] = PreTrainedConfig.get_choice_class(fields.pop("type"))(**fields)
    casil, bc = built["casil"], built["bc"]
    assert (built["bc_small"].n_layers, built["bc_small"].dim_feedforward) == (casil.n_layers, casil.dim_feedforward)
    assert bc.n_layers > casil.n_layers
    bc_size = (bc.n_layers, bc.dim_feedforward)
    assert built["casil_bc_size"].low_level_size == bc_size == built["casil_low_level_bc_size"].low_level_size
    assert (built["casil_low_level_bc_size"].n_layers, built["casil_low_level_bc_size"].dim_feedforward) == (
        casil.n_layers, casil.dim_feedforward)
    assert built["bc_large"].dim_feedforward > bc.dim_feedforward


def test_several_budgets_are_separate_runs_smallest_first_with_a_plateau(tmp_path, monkeypatch):
    """`--steps 400 100 200`: one cell per budget (its steps in the cell name), all of the smallest budget before
    any larger one; the main table is the largest budget's, and the budget table's plateau is the first budget
    within tolerance of the best."""
    import json

    import pytest

    from lerobot_casil.bench import benchmark as bench

    score = {("bc", 100): 0.30, ("bc", 200): 0.80, ("bc", 400): 0.82, ("casil", 100): 0.50, ("casil", 200): 0.55,
             ("casil", 400): 0.90}
    runs = []

    def fake_cell(method, env, demos, seed, args):
        runs.append((args.steps, method, seed, bench.cell_name(method, env, demos, seed, args)))
        return {"method": method, "env": env, "demos": demos, "seed": seed, "steps": args.steps,
                "success": score[(method, args.steps)] + 0.02 * (seed - 1000), "subtasks": None,
                "train_s": 60.0, "eval_s": 30.0}

    monkeypatch.setattr(bench, "run_cell", fake_cell)
    out = tmp_path / "out"
    bench.main(["--methods", "casil", "bc", "--envs", "fetch", "--demos", "20", "--seeds", "2", "--steps", "400",
                "100", "200", "--eval-episodes", "10", "--work", str(tmp_path / "work"), "--out", str(out)])
    assert [steps for steps, *_ in runs] == [100] * 4 + [200] * 4 + [400] * 4
    assert len({name for *_, name in runs}) == 12 and all(f"__{s}steps__" in n for s, _, _, n in runs)
    rows = {r["method"]: r for r in json.loads((out / "results.json").read_text())["rows"]}
    assert rows["bc"]["success_mean"] == pytest.approx(0.83) and rows["bc"]["seeds"] == 2  # 400 steps only
    assert [p["steps"] for p in rows["bc"]["budget_curve"]] == [100, 200, 400]
    assert rows["bc"]["plateau_budget"] == 200 and rows["casil"]["plateau_budget"] == 400
    table = (out / "results.md").read_text()
    assert "by training budget" in table and "| BC | fetch | 20 | 2 | 200 | 100: 31; 200: 81; 400: 83 |" in table
    assert (out / "budget_curves.png").stat().st_size > 0
    with pytest.raises(SystemExit):
        bench.main(["--methods", "bc", "--envs", "fetch", "--steps", "100", "200", "--curve-every", "50"])


def test_imported_cells_are_not_trained_again_and_never_overwrite(tmp_path, monkeypatch):
    """results.json keeps every cell by name; `--import-cells` puts them into a fresh work folder, where the real
    `run_cell` returns them without training, and a cell already in the work folder is kept."""
    import json

    import pytest

    from lerobot_casil.bench import benchmark as bench

    real_run_cell = bench.run_cell

    def fake_cell(method, env, demos, seed, args):
        return {"method": method, "env": env, "demos": demos, "seed": seed, "steps": args.steps,
                "success": 0.5 if method == "bc" else 0.7, "subtasks": None, "train_s": 60.0, "eval_s": 30.0}

    monkeypatch.setattr(bench, "run_cell", fake_cell)
    first = tmp_path / "first"
    grid = ["--methods", "casil", "bc", "--envs", "fetch", "--demos", "20", "--seeds", "1", "--steps", "100",
            "--eval-episodes", "10"]
    bench.main([*grid, "--work", str(tmp_path / "work1"), "--out", str(first)])
    saved = json.loads((first / "results.json").read_text())["cells"]
    assert sorted(saved) == sorted(bench.cell_name(m, "fetch", 20, 1000, _cell_args(steps=100))
                                   for m in ("casil", "bc"))

    work = tmp_path / "work2"
    kept = work / "cells" / f"{next(n for n in saved if n.startswith('bc__'))}.json"
    kept.parent.mkdir(parents=True)
    kept.write_text(json.dumps({**saved[kept.stem], "success": 0.1}))
    assert bench.import_cells([first / "results.json"], work) == 1  # casil's; bc's was already there

    def no_training(*a, **k):
        raise AssertionError("an imported cell was trained again")

    monkeypatch.setattr(bench, "run_cell", real_run_cell)
    monkeypatch.setattr(bench, "dataset", no_training)
    monkeypatch.setattr(bench, "run_cli", no_training)
    out = tmp_path / "second"
    bench.main([*grid, "--work", str(work), "--out", str(out), "--import-cells", str(first / "results.json")])
    rows = {r["method"]: r for r in json.loads((out / "results.json").read_text())["rows"]}
    assert rows["casil"]["success_mean"] == pytest.approx(0.7) and rows["bc"]["success_mean"] == pytest.approx(0.1)

    bad = tmp_path / "old_results.json"
    bad.write_text(json.dumps({"rows": []}))
    with pytest.raises(SystemExit, match="old_results.json"):
        bench.import_cells([bad], work)


def _cell_args(**kw):
    import argparse

    defaults = {"curve_every": 0, "observations": "state", "perturb": False, "eval_episodes": 10, "lr": None}
    return argparse.Namespace(**{**defaults, **kw})


def test_learning_rates_are_separate_cells_rows_and_training_options(tmp_path, monkeypatch):
    """`--lr 1e-3 2.5e-4`: one cell per method and rate (the rate in the cell name, cells without one keep their
    old names), lerobot-train gets `--policy.optimizer_lr`, and each rate is a row of its own in the tables."""
    import json

    import pytest

    from lerobot_casil.bench import benchmark as bench

    assert bench.cell_name("bc", "fetch", 20, 1000, _cell_args(steps=100)) == "bc__fetch__20demos__seed1000__100steps__10eval"
    assert bench.cell_name("bc", "fetch", 20, 1000, _cell_args(steps=100, lr=1e-3)).endswith("__lr0.001")

    commands = []

    class Stop(Exception):
        pass

    def capture(cmd, *a, **k):
        commands.append(cmd)
        raise Stop

    monkeypatch.setattr(bench, "dataset", lambda *a: tmp_path / "data")
    monkeypatch.setattr(bench, "run_cli", capture)
    with pytest.raises(Stop):
        bench.run_cell("bc", "fetch", 20, 1000, _cell_args(steps=100, lr=2.5e-4, work=tmp_path / "w0"))
    with pytest.raises(Stop):
        bench.run_cell("bc", "fetch", 20, 1000, _cell_args(steps=100, work=tmp_path / "w1"))
    assert "--policy.optimizer_lr=0.00025" in commands[0]
    assert not any(a.startswith("--policy.optimizer_lr") for a in commands[1])

    seen = []

    def fake_cell(method, env, demos, seed, args):
        seen.append(bench.cell_name(method, env, demos, seed, args))
        return {"method": method, "env": env, "demos": demos, "seed": seed, "steps": args.steps, "lr": args.lr,
                "success": {1e-3: 0.6, 2.5e-4: 0.4}[args.lr] + (0.1 if method == "casil" else 0.0),
                "subtasks": None, "train_s": 60.0, "eval_s": 30.0}

    monkeypatch.setattr(bench, "run_cell", fake_cell)
    out = tmp_path / "out"
    bench.main(["--methods", "casil", "bc", "--envs", "fetch", "--demos", "20", "--seeds", "1", "--steps", "100",
                "--eval-episodes", "10", "--lr", "1e-3", "2.5e-4", "--work", str(tmp_path / "work"), "--out", str(out)])
    assert len(set(seen)) == 4
    rows = {(r["method"], r["lr"]): r["success_mean"] for r in json.loads((out / "results.json").read_text())["rows"]}
    assert rows == pytest.approx({("casil", 1e-3): 0.7, ("casil", 2.5e-4): 0.5, ("bc", 1e-3): 0.6, ("bc", 2.5e-4): 0.4})
    table = (out / "results.md").read_text()
    assert "| BC, lr 0.00025 | 40.0 +- 0.0 |" in table and "| CasIL, lr 0.001 | 70.0 +- 0.0 |" in table
    with pytest.raises(SystemExit):
        bench.main(["--methods", "bc", "--envs", "fetch", "--lr", "0"])
