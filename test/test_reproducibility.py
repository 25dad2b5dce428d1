"""A robot's numbers depend on its job alone, in any process, and its saved weights replay them.

- The same Job trained in a fresh process and late in a process that has trained other jobs,
  with another torch thread count, gives bit-identical fitness, curve and weights.
- `python -m codesign_ros evaluate` of a finished run's best.safetensors and of every
  robots/<id>.safetensors, in a fresh process, prints exactly the recorded fitness.
"""
import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from codesign_ros.config import load_config
from codesign_ros.evolution import run_codesign

ROOT = Path(__file__).resolve().parent.parent

TRAIN = textwrap.dedent("""
    import json, sys
    import numpy as np, torch
    from codesign_ros.config import load_config
    from codesign_ros.evolution import Job, train_job
    from codesign_ros.morphology import body_hash, random_body
    from codesign_ros.weights import data_sha256
    method, threads, before = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    torch.set_num_threads(threads)
    cfg = load_config(task="Carrier-v1", method=method, ppo=dict(
        num_steps=64, num_envs=2, num_minibatches=2, update_epochs=2, num_updates=3,
        eval_interval=3))
    rng = np.random.default_rng(5)
    bodies = [body_hash(random_body((5, 5), rng)) for _ in range(3)]
    def job(i):
        return Job.for_robot(cfg, i, bodies[i], f"j{i}")
    for i in range(1, 1 + before):   # other jobs first: the process has a history
        train_job(job(i))
    r = train_job(job(0))
    print(json.dumps({"fitness": repr(r.fitness), "curve": r.curve,
                      "weights": data_sha256(r.weights)}))
""")


def _python(*args, timeout=600) -> str:
    out = subprocess.run([sys.executable, *args], capture_output=True, text=True,
                         timeout=timeout, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


@pytest.mark.processes
@pytest.mark.parametrize("method", ["mlp", "gat-local"])
def test_the_same_job_gives_the_same_numbers_in_any_process(method):
    fresh = json.loads(_python("-c", TRAIN, method, "1", "0").splitlines()[-1])
    late = json.loads(_python("-c", TRAIN, method, "2", "1").splitlines()[-1])
    assert late == fresh


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluate") / "run"
    run_codesign(load_config(ROOT / "config" / "smoke.yaml", task="Carrier-v1",
                             method="gat-local", seed=1), out)
    return out


def test_evaluate_replays_the_recorded_fitness_of_every_saved_robot(finished_run):
    files = [finished_run / "best.safetensors",
             *sorted((finished_run / "robots").glob("*.safetensors"))]
    printed = _python("-m", "codesign_ros", "evaluate", *map(str, files))
    returns = {Path(m.group(1)): float(m.group(2)) for m in
               re.finditer(r"^(\S+): return (\S+)", printed, re.MULTILINE)}
    assert set(returns) == set(files)
    best = json.loads((finished_run / "best.json").read_text())
    assert returns[finished_run / "best.safetensors"] == best["fitness"]
    for f in files[1:]:
        recorded = json.loads(f.with_suffix(".json").read_text())
        assert returns[f] == recorded["fitness"], f.name
    assert "DIFFERENT" not in printed


def test_evaluate_check_counts_the_robots_that_replay_and_fails_otherwise(finished_run, tmp_path):
    from codesign_ros import weights
    best = finished_run / "best.safetensors"
    meta = weights.read_metadata(best.read_bytes())
    wrong = tmp_path / "wrong.safetensors"   # the same robot, a recorded fitness it did not earn
    weights.save(weights.load(best), wrong, dict(meta, fitness=repr(float(meta["fitness"]) + 1)))
    done = subprocess.run([sys.executable, "-m", "codesign_ros", "evaluate", "--check",
                           str(best), str(wrong)], capture_output=True, text=True, timeout=300,
                          cwd=ROOT)
    lines = done.stdout.splitlines()
    assert done.returncode == 1, done.stderr[-3000:]
    said = {line.split(": return")[0]: line for line in lines if ": return" in line}
    assert "the same" in said[str(best)] and "DIFFERENT" in said[str(wrong)]
    assert lines[-1] == "1 of 2 replay to their recorded fitness"
    alone = _python("-m", "codesign_ros", "evaluate", "--check", str(best))   # exit 0
    assert alone.splitlines()[-1] == "1 of 1 replays to its recorded fitness"


def test_evaluate_explains_a_missing_or_broken_file(tmp_path):
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    for path, why in ((tmp_path / "missing.safetensors", "cannot read"), (bad, "corrupt")):
        out = subprocess.run([sys.executable, "-m", "codesign_ros", "evaluate", str(path)],
                             capture_output=True, text=True, timeout=120, cwd=ROOT)
        assert out.returncode == 2 and why in out.stderr, out.stderr
