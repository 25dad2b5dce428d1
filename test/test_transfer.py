"""The transfer experiment's summary (experiments/transfer.py --summary-only) from its files."""
import importlib
import json

import pytest


def _transfer():
    return importlib.import_module("transfer")   # experiments/ is on the path (pytest.ini)


def _parent(variant, body, jump_starts):
    return {"task": "Walker-v0", "variant": variant, "parent_body": body, "parent_seed": 0,
            "parent_fitness": 1.0,
            "children": [{"child": c, "body": f"{body}-{c}", "inherited": j, "fresh": 0.0,
                          "jump_start": j} for c, j in enumerate(jump_starts)]}


def test_the_summary_is_recomputed_from_the_files_under_current_names(tmp_path):
    # two parents recorded under gat-moments' old label: children's jump-starts 1, 3 and 5, 7
    old = "gat-local/rows+node-norm+moments"
    (tmp_path / "Walker-v0.json").write_text(json.dumps({
        "task": "Walker-v0", "children_per_parent": 2,
        "parents": [_parent(old, "a", [1.0, 3.0]), _parent(old, "b", [5.0, 7.0])]}))
    summary = _transfer().main(["--summary-only", "--tasks", "Walker-v0", "--variants",
                                "gat-moments", "--out", str(tmp_path)])
    row = summary["Walker-v0"]["gat-moments"]
    assert row["parents"] == 2 and row["children"] == 4
    assert row["jump_start"] == pytest.approx(4.0)
    # over parents (means 2 and 6): 4 +- t(0.975, 1) * s / sqrt(2), t = 12.7062 (a t table)
    half = 12.7062047 * (2 ** 0.5 * 2.0) / 2 ** 0.5
    assert row["interval95"] == pytest.approx([4.0 - half, 4.0 + half], rel=1e-6)
    assert row["positive"] == 1.0
    assert "| Walker-v0 | gat-moments | 2 | 4 | +4.000 |" in (tmp_path / "summary.md").read_text()


def test_a_summary_without_results_says_so(tmp_path):
    with pytest.raises(SystemExit, match="no results under"):
        _transfer().main(["--summary-only", "--out", str(tmp_path)])
