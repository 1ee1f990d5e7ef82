"""The paired report of weight-averaging runs takes a checkpoint's trained side from the default run's cell only
when the two runs' trained weights are bit-identical, and scores it with `--policy.ema_decay=0` otherwise."""

import argparse
import json

import pytest
import torch
from safetensors.torch import save_file

import benchmarks.weight_average_report as report
from lerobot_casil.bench.benchmark import cell_name, run_name


def _args(work):
    return argparse.Namespace(work=work, steps=200, curve_every=100, eval_episodes=10, eval_seed=1000, perturb=False,
                              observations="state", image_size=64, lr=None, option_gail_env_steps=0)


def _checkpoint(work, method, args, step, tensors):
    folder = work / "runs" / run_name(method, "maze", 20, 1000, args) / "checkpoints" / f"{step:06d}" / "pretrained_model"
    folder.mkdir(parents=True)
    save_file(tensors, str(folder / "model.safetensors"))


def _cell(work, method, args, curve):
    path = work / "cells" / f"{cell_name(method, 'maze', 20, 1000, args)}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"training_curve": curve}))


def test_trained_side_reuses_only_bit_identical_default_runs(tmp_path, monkeypatch):
    args = _args(tmp_path)
    w = torch.arange(6, dtype=torch.float32).reshape(2, 3)
    # Step 100: the averaged run's trained weights equal the default's; step 200: they differ in one element.
    _checkpoint(tmp_path, "casil_ema", args, 100, {"w": w, "weight_average.w": w * 0.5})
    _checkpoint(tmp_path, "casil", args, 100, {"w": w.clone()})
    _checkpoint(tmp_path, "casil_ema", args, 200, {"w": w, "weight_average.w": w * 0.5})
    changed = w.clone()
    changed[1, 2] += 1e-6
    _checkpoint(tmp_path, "casil", args, 200, {"w": changed})
    _cell(tmp_path, "casil", args, [{"steps": 100, "success": 0.3, "subtasks": 2.0},
                                    {"steps": 200, "success": 0.4, "subtasks": 2.5}])
    _cell(tmp_path, "casil_ema", args, [{"steps": 100, "success": 0.5, "subtasks": 2.2},
                                        {"steps": 200, "success": 0.6, "subtasks": 2.7}])
    scored = []

    def fake_evaluate(ckpt, env, episodes, seed, out, tag, env_args=(), videos=True):
        scored.append((ckpt.parent.name, list(env_args)))
        out.mkdir(parents=True)
        overall = {"pc_success": 10.0, "avg_sum_reward": 1.5, "n_episodes": episodes}
        (out / "eval_info.json").write_text(json.dumps({"overall": overall}))
        return overall

    monkeypatch.setattr(report, "evaluate", fake_evaluate)
    args.pairs, args.envs, args.demos, args.seeds = [("casil_ema", "casil")], ["maze"], [20], 1
    (row,) = report.paired_rows(args)
    first, second = row["points"]
    assert first["trained"] == {"success": 0.3, "subtasks": 2.0} and "bit-identical" in first["source"]
    assert second["trained"] == {"success": 0.1, "subtasks": 1.5} and "ema_decay=0" in second["source"]
    assert second["averaged"] == {"success": 0.6, "subtasks": 2.7}
    assert scored == [("000200", ["--policy.ema_decay=0"])]
    # The score of the trained weights is cached: a second report evaluates nothing.
    report.paired_rows(args)
    assert len(scored) == 1


def test_a_missing_averaged_cell_names_the_benchmark_command(tmp_path):
    args = _args(tmp_path)
    args.pairs, args.envs, args.demos, args.seeds = [("bc_ema", "bc")], ["maze"], [20], 1
    with pytest.raises(SystemExit, match="--methods bc_ema --envs maze"):
        report.paired_rows(args)
