"""The held-out-order rollout report builds its tables from cached cells alone (`--report-only`)."""

import json

import pytest

from benchmarks.prior_order_rollouts import HELD_OUT, main

SEEN = ["0123"]


def write_cell(work, variant, seed, order, subtasks, success=0.0):
    path = work / "cells" / f"{variant}__seed{seed}__3000steps__{order}__50eval.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"variant": variant, "seed": seed, "order": order, "held_out": order in HELD_OUT,
                                "success": success, "ordered_subtasks": subtasks, "episodes": 50}))


def test_report_only_averages_whole_seeds_and_counts_them_per_variant(tmp_path):
    work, out = tmp_path / "work", tmp_path / "out"
    for seed, subtasks in ((1000, 1.0), (1001, 2.0)):
        for order in HELD_OUT + SEEN:
            write_cell(work, "casil", seed, order, subtasks)
    for order in HELD_OUT + SEEN:
        write_cell(work, "casil_oracle", 1000, order, 3.0, success=0.5)
    write_cell(work, "bc", 1000, HELD_OUT[0], 4.0)  # one order only: no whole seed of held-out orders

    main(["--report-only", "--work", str(work), "--out", str(out), "--seeds", "1000", "1001", "1002",
          "--seen-orders", *SEEN, "--variants", "casil", "casil_oracle", "bc"])

    summary = (out / "prior_order_rollouts.md").read_text().split("Per order")[0]
    rows = {line.split(" | ")[0].lstrip("| "): line for line in summary.splitlines() if line.startswith("| ")}
    assert rows["CasIL (generator alone)"].endswith("| 2 |")
    assert "1.50 +- 0.50" in rows["CasIL (generator alone)"]  # the two seeds' means, 1.0 and 2.0
    assert "3.00 +- 0.00 | 50.0 +- 0.0 %" in rows["CasIL, the expert's true phases as labels (upper bound, not a method)"]
    assert rows["BC (goal text)"].count("not run") == 4  # held-out and seen orders: success and subtasks
    saved = json.loads((out / "prior_order_rollouts.json").read_text())
    assert len(saved["evaluations"]) == 2 * 5 + 5 + 1 and not (work / "runs").exists()  # nothing trained


def test_report_only_without_cached_cells_says_what_to_run(tmp_path):
    with pytest.raises(SystemExit, match="run without --report-only first"):
        main(["--report-only", "--work", str(tmp_path / "empty"), "--out", str(tmp_path / "out")])
