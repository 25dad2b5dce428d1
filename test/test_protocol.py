"""The co-design experiment's own rules (codesign_ros/protocol.py) and their bookkeeping."""
import json
import math

import learning_compare  # bench/, on the tests' path (pytest.ini)
import pytest
import summarize_codesign  # experiments/

from codesign_ros.config import load_config
from codesign_ros.evolution import run_codesign
from codesign_ros.protocol import best_within, cost_curve, equal_compute, learning_check, robot_cost

SMOKE = "config/smoke.yaml"


def _run(curve):
    return {"curve": [[u, v] for u, v in curve.items()]}


def test_the_check_takes_the_smallest_count_whose_gain_interval_is_above_zero():
    # gains at 60 straddle zero, at 80 they are all positive: 80
    runs = [_run({0: 0.0, 20: 0.1, 60: g60, 80: g80, 100: 1.0, 120: 1.0})
            for g60, g80 in ((0.3, 0.5), (-0.2, 0.6), (0.1, 0.4))]
    check = learning_check(runs)
    assert check["updates"] == 80
    assert check["gains"][60]["low"] < 0 < check["gains"][80]["low"]
    assert check["gains"][80]["mean"] == pytest.approx(0.5)
    assert learning_check(runs, candidates=(60,))["updates"] is None   # none passes: None


def test_the_check_reads_the_gain_at_the_count_not_the_best_before_it():
    # a policy that jumps at 20 and falls back: its best is above its start, its gain at 60 not
    runs = [_run({0: 0.1, 20: 0.9 + k, 60: 0.1 - 0.01 * k}) for k in range(3)]
    assert learning_check(runs, candidates=(60,))["updates"] is None


@pytest.mark.processes  # learning_compare trains each run in a process of its own
def test_the_check_on_real_learning_benchmark_runs(tmp_path):
    learning_compare.main(["--tasks", "Walker-v0", "--variants", "mlp", "--seeds", "0,1",
                           "--random-bodies", "0", "--updates", "2", "--every", "1",
                           "--episode-steps", "50", "--jobs", "1", "--out", str(tmp_path),
                           "--check"])
    report = json.loads((tmp_path / "check-seeds0-1.json").read_text())["Walker-v0"]
    assert report["runs"] == 2 and report["updates"] is None   # 2 updates reach no candidate
    runs = learning_compare.load_runs(tmp_path)
    gains = learning_check(runs, candidates=(2,))["gains"][2]
    expected = [dict(r["curve"])[2] - dict(r["curve"])[0] for r in runs]
    assert gains["n"] == 2 and gains["mean"] == pytest.approx(sum(expected) / 2)


def test_costs_accumulate_in_training_order_and_cut_at_the_budget():
    rows = [{"id": 2, "fitness": 5.0, "cpu_s": 30.0, "wall_s": 99.0},
            {"id": 0, "fitness": 1.0, "cpu_s": 10.0, "wall_s": 99.0},
            {"id": 1, "fitness": 3.0, "cpu_s": "", "wall_s": 20.0}]   # recorded before cpu_s
    assert robot_cost(rows[2]) == 20.0 and robot_cost(rows[0]) == 30.0
    spent, best = cost_curve(rows)
    assert spent.tolist() == [10.0, 30.0, 60.0] and best.tolist() == [1.0, 3.0, 5.0]
    assert best_within(rows, 30.0) == 3.0 and best_within(rows, 59.0) == 3.0
    assert best_within(rows, 1e9) == 5.0 and math.isnan(best_within(rows, 5.0))


@pytest.mark.codesign
def test_equal_compute_on_two_smoke_runs(tmp_path):
    runs = []
    for method in ("mlp", "gat-local"):
        out = tmp_path / method
        run_codesign(load_config(SMOKE, method=method, robots=6), out)
        runs.append(summarize_codesign.export(out, tmp_path / "results"))
    for r in runs:   # every robot's core-seconds were recorded, and exported
        assert all(isinstance(row["cpu_s"], float) and row["cpu_s"] > 0 for row in r["rows"])
    table = {e["method"]: e for e in equal_compute(runs)}
    totals = {r["method"]: cost_curve(r["rows"])[0][-1] for r in runs}
    cheapest = min(totals, key=totals.get)
    for e in table.values():
        assert e["cheapest"] == cheapest and e["budget_core_s"] == totals[cheapest]
        assert not e["legacy_cost"]
        assert e["best_at_budget"][0] <= e["final_best"][0]
    # the cheapest run spends its whole run within the budget: its best there is its final best
    assert table[cheapest]["best_at_budget"] == table[cheapest]["final_best"]
    md, data = summarize_codesign.tables(runs)
    assert "### At equal compute" in md
    # the summary's cut is protocol's, with the paired differences at the budget beside it
    assert [{k: v for k, v in e.items() if not k.startswith("minus_")}
            for e in data["equal_compute"]] == equal_compute(runs)
    by = {e["method"]: e for e in data["equal_compute"]}
    assert by["gat-local"]["minus_mlp"]["mean"] == \
        by["gat-local"]["best_at_budget"][0] - by["mlp"]["best_at_budget"][0]
