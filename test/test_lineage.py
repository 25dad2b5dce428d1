"""The lineage experiment's bookkeeping (experiments/lineage.py) on a two-generation chain."""
import importlib.util
import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
METHODS = ["mlp", "mlp-transfer", "gat-local/rows"]


def _lineage():
    """The experiment's module, imported by name: its pool's processes import it again."""
    return importlib.import_module("lineage")   # experiments/ is on the path (pytest.ini)


@pytest.fixture(scope="module")
def chains(tmp_path_factory):
    out = tmp_path_factory.mktemp("lineage")
    lineage = _lineage()
    args = ["--config", str(ROOT / "config" / "smoke.yaml"), "--tasks", "Walker-v0",
            "--methods", ",".join(METHODS), "--generations", "2", "--updates", "2",
            "--every", "1", "--random-bodies", "1", "--seeds", "3", "--jobs", "2",
            "--out", str(out)]
    summary = lineage.main(args)
    return lineage, out, args, summary


def _chain(out, name):
    path = out / "Walker-v0" / "random0-seed3" / f"{name.replace('/', '_')}.json"
    return json.loads(path.read_text())


def _timeless(x):
    if isinstance(x, dict):
        return {k: _timeless(v) for k, v in x.items() if k != "wall_s"}
    if isinstance(x, list):
        return [_timeless(v) for v in x]
    return x


def test_every_method_walks_the_same_bodies(chains):
    lineage, out, _, _ = chains
    recs = {name: _chain(out, name) for name in METHODS}
    bodies = {name: [g["body"] for g in r["generations"]] for name, r in recs.items()}
    assert len(set(map(tuple, bodies.values()))) == 1
    first = bodies["mlp"]
    assert len(first) == 3 and len(set(first)) == 3   # three bodies, each new in the chain
    start = lineage.start_bodies((4, 4), 1)["random0"]
    assert [b.key for b in lineage.chain_bodies(start, 3, 2)] == first


def test_the_mlps_fresh_control_is_the_same_job_as_mlps_child(chains):
    lineage, out, args, _ = chains
    from codesign_ros.config import load_config
    mlp, transfer = _chain(out, "mlp"), _chain(out, "mlp-transfer")
    controls = lineage.controls(out, transfer)
    # mlp's own chain, generation by generation (generation 0 the transfer chain's own run of
    # the same job: the same numbers, its own wall time)
    assert _timeless(controls) == _timeless(mlp["generations"])
    cfg = load_config(ROOT / "config" / "smoke.yaml", task="Walker-v0")
    cfg = cfg.replace(ppo=cfg.ppo.__class__(**{**cfg.ppo.__dict__, "num_updates": 2,
                                              "eval_interval": 1}))
    bodies = lineage.chain_bodies(lineage.start_bodies((4, 4), 1)["random0"], 3, 2)
    for g, body in enumerate(bodies):
        fresh_for_transfer = lineage.make_job(cfg, "mlp-transfer", body, 3, g, None)
        assert lineage.job_key(fresh_for_transfer) == mlp["generations"][g]["key"]
    # the inheriting chain starts where mlp starts and then inherits: other jobs, same seeds
    assert transfer["generations"][0]["key"] == mlp["generations"][0]["key"]
    assert all(t["key"] != m["key"] for t, m in zip(transfer["generations"][1:],
                                                   mlp["generations"][1:]))
    # a GAT's controls are its own fresh runs of the same bodies
    gat = _chain(out, "gat-local/rows")
    assert [("fresh" in g) for g in gat["generations"]] == [False, True, True]
    assert lineage.controls(out, gat)[0] == gat["generations"][0]


def test_a_chain_resumes_and_retrains_a_missing_parent_to_its_record(chains):
    lineage, out, args, summary = chains
    before = _chain(out, "gat-local/rows")
    path = out / "Walker-v0" / "random0-seed3" / "gat-local_rows.json"
    cut = dict(before, generations=before["generations"][:2])
    path.write_text(json.dumps(cut))
    shutil.rmtree(out / "jobs")           # another machine: no trained weights at all
    again = lineage.main(args)
    # the same chain again, to the bit (only the wall times differ)
    assert _timeless(_chain(out, "gat-local/rows")) == _timeless(before)
    assert again["tasks"]["Walker-v0"].keys() == summary["tasks"]["Walker-v0"].keys()
    rows = again["tasks"]["Walker-v0"]["gat-local/rows"]
    assert [r["generation"] for r in rows] == [0, 1, 2]
    assert rows[0]["difference"]["mean"] == 0.0   # generation 0 is its own control
    assert (out / "summary.md").read_text().count("| Walker-v0 |") == 3 * 3
    assert (out / "fitness.png").stat().st_size > 0


def test_an_unknown_method_is_one_line():
    with pytest.raises(SystemExit):
        _lineage().main(["--methods", "mlp,nope"])


def test_the_summary_reads_a_chain_recorded_under_an_old_label(chains, tmp_path):
    lineage, out, _, summary = chains
    # a chain as files written before gat-moments had its name carry it (variants.LEGACY_NAMES)
    rec = dict(_chain(out, "gat-local/rows"), method="gat-local/rows+node-norm+moments")
    where = tmp_path / "Walker-v0" / "random0-seed3"
    where.mkdir(parents=True)
    (where / "gat-local_rows+node-norm+moments.json").write_text(json.dumps(rec))
    again = lineage.main(["--summary-only", "--tasks", "Walker-v0", "--methods", "gat-moments",
                          "--out", str(tmp_path)])
    assert again["tasks"]["Walker-v0"]["gat-moments"] == \
        summary["tasks"]["Walker-v0"]["gat-local/rows"]
    assert (tmp_path / "summary.md").read_text().count("| Walker-v0 | gat-moments |") == 3
