"""One pool, many runs: trainer workers started with `runs:=...` serve several managers at once.

Real node processes on Fast DDS. Each run ends with exactly its single-process result (a job's
result depends on the job alone), every robot is trained once, and the workers say how busy
they were (their stats_file).
"""
import json
import signal
import subprocess
import sys

from codesign_ros.config import load_config
from codesign_ros.evolution import run_codesign
from codesign_ros.pool import pool_stats

SMOKE = "config/smoke.yaml"


def _stop(system, names):
    """SIGINT each worker by PID; return its stats file's content."""
    for name in names:
        system.procs[name].send_signal(signal.SIGINT)
    stats = {}
    for name in names:
        assert system.procs[name].wait(timeout=30) == 0, system.log(name)
        log = system.log(name)
        assert "Traceback" not in log, log
        assert " jobs from " in log and "; busy " in log, log  # the shutdown line
        stats[name] = json.loads((system.tmp / f"{name}-stats.json").read_text())
    return stats


def test_one_pool_serves_two_runs_each_exactly_as_alone(system, smoke_reference, tmp_path):
    ref = {"/p1": smoke_reference, "/p2": tmp_path / "reference-seed1"}
    run_codesign(load_config(SMOKE, seed=1), ref["/p2"])
    out = {"/p1": tmp_path / "p1", "/p2": tmp_path / "p2"}
    for ns, seed in (("/p1", 0), ("/p2", 1)):
        # a job handed out is held for its worker for a minute, not 5 s: on a loaded machine
        # a claim can take longer than 5 s, and no lease may expire here
        system.start(f"manager{ns[1:]}", "evolution_manager", f"config:={SMOKE}",
                     f"seed:={seed}", f"output_dir:={out[ns]}", "rerun:=off",
                     "claim_timeout_s:=60.0", remaps=(f"__ns:={ns}",))
    for ns in out:
        system.wait_log(f"manager{ns[1:]}", "waiting for trainer workers")
    workers = ("w1", "w2")
    for name in workers:  # in the default namespace: they find the runs by their names
        system.start(name, "trainer_worker", f"worker_name:={name}", "runs:=/p1,/p2",
                     f"stats_file:={tmp_path / f'{name}-stats.json'}")
    for ns in out:
        manager = system.procs[f"manager{ns[1:]}"]
        assert manager.wait(timeout=300) == 0, system.log(f"manager{ns[1:]}")
    stats = _stop(system, workers)
    budget = load_config(SMOKE).budget
    for ns in out:
        assert (out[ns] / "generations.jsonl").read_text() == \
            (ref[ns] / "generations.jsonl").read_text(), ns
        assert json.loads((out[ns] / "summary.json").read_text()) == \
            json.loads((ref[ns] / "summary.json").read_text()), ns
        robots = [json.loads(p.read_text()) for p in (out[ns] / "robots").glob("*.json")]
        assert sorted(r["id"] for r in robots) == list(range(budget)), ns
        assert {r["worker"] for r in robots} <= set(workers), ns
        status = json.loads((out[ns] / "status.json").read_text())
        # no lease expired, nothing dropped: no robot was trained twice. A job given back is
        # one that answered a call its worker had given up on (its manager busy making a
        # generation on a loaded machine), never one a worker had started
        late = sum(system.log(w).count(f" of {ns} back: a late answer") for w in workers)
        assert status["leases"] == {"expired": 0, "released": late}, status
        assert status["dropped"] == {}, status
    # every result the pool sent was taken, once: the pool trained each robot of each run once
    served = {ns: sum(s["jobs_by_run"].get(ns, 0) for s in stats.values()) for ns in out}
    assert served == {"/p1": budget, "/p2": budget}, stats
    for s in stats.values():
        assert s["runs"] == ["/p1", "/p2"] and s["busy_s"] > 0
        assert all(j["outcome"] == "result" for j in s["jobs"])
    # served side by side, not one run after the other: each run's first job was claimed
    # before the other's last result
    jobs = [j for s in stats.values() for j in s["jobs"]]
    first = {ns: min(j["start"] for j in jobs if j["run"] == ns) for ns in out}
    last = {ns: max(j["end"] for j in jobs if j["run"] == ns) for ns in out}
    assert first["/p1"] < last["/p2"] and first["/p2"] < last["/p1"], (first, last)
    pool = pool_stats(list(stats.values()))
    print(f"\npool of 2 workers, 2 runs: busy {pool['busy_fraction']:.1%} of their lives, "
          f"{pool['window_busy_fraction']:.1%} from the first claim to the last result; jobs "
          f"{pool['jobs_by_worker']}")
    assert 0 < pool["busy_fraction"] <= 1 and 0 < pool["window_busy_fraction"] <= 1
    assert pool["jobs_by_run"] == served and pool["jobs_served"] == 2 * budget


def test_a_worker_with_runs_auto_serves_every_run_it_finds(system, ros_here, tmp_path):
    # the worker first, then two managers: in /q1 and in the default namespace ("/"); bad
    # status messages in /q1 wait for the worker there (latched)
    from std_msgs.msg import String

    from codesign_ros.nodes.common import LATCHED, STATUS
    ref = tmp_path / "reference"
    small = {"robots": 3, "population_size": 3}
    run_codesign(load_config(SMOKE, **small), ref)
    system.start("worker", "trainer_worker", "worker_name:=finder", "runs:=auto",
                 f"stats_file:={tmp_path / 'worker-stats.json'}")
    system.wait_log("worker", "serving every run on the domain")
    bad = ros_here.create_publisher(String, f"/q1/{STATUS}", LATCHED)
    for text in ("not json", "[]", '{"run_id": 3, "queued": [], "finished": false}',
                 '{"queued": [1]}'):
        bad.publish(String(data=text))
    out = {"/q1": tmp_path / "q1", "/": tmp_path / "root"}
    for i, ns in enumerate(out):
        system.start(f"manager{i}", "evolution_manager", f"config:={SMOKE}", "robots:=3",
                     "population_size:=3", f"output_dir:={out[ns]}", "rerun:=off",
                     remaps=(f"__ns:={ns}",))
    for i in range(len(out)):
        assert system.procs[f"manager{i}"].wait(timeout=300) == 0, system.log(f"manager{i}")
    stats = _stop(system, ["worker"])["worker"]
    log = system.log("worker")
    assert "found a run in /q1: serving it" in log and "found a run in /: serving it" in log
    assert "dropped a status message of /q1" in log  # and it went on
    assert stats["jobs_by_run"] == {"/": 3, "/q1": 3}, stats
    assert len(stats["run_ids"]) == 2
    for ns, folder in out.items():
        assert (folder / "generations.jsonl").read_text() == \
            (ref / "generations.jsonl").read_text(), ns


def test_a_bad_runs_value_stops_the_worker_with_one_line(system):
    for i, (value, why) in enumerate((
            ("exp1", "'exp1' is not a namespace (namespace must be absolute, it must lead "
                     "with a '/')"),
            ("/ok,/9lives", "'/9lives' is not a namespace (namespace must not have a token "
                            "that starts with a number)"),
            ("/a,,/b", "an empty namespace in '/a,,/b'"))):
        worker = system.start(f"worker{i}", "trainer_worker", f"runs:={value}")
        assert worker.wait(timeout=60) == 2
        log = system.log(f"worker{i}")
        lines = [line for line in log.splitlines() if "parameter runs" in line]
        assert lines == [f"trainer_worker: parameter runs: {why}; give runs:=/exp1,/exp2, "
                         "runs:=auto or nothing"], log
        assert "Traceback" not in log


def test_the_pool_experiment_runs_a_grid_at_once_and_reports_the_busy_fraction(
        system, smoke_reference, tmp_path):
    ref1 = tmp_path / "reference-seed1"
    run_codesign(load_config(SMOKE, seed=1), ref1)
    out = tmp_path / "pool"
    done = subprocess.run(
        [sys.executable, "experiments/pool.py", "--config", SMOKE, "--tasks", "Thrower-v0",
         "--methods", "gat-local", "--seeds", "0,1", "--workers", "2", "--rerun", "off",
         "--domain", system.env["ROS_DOMAIN_ID"], "--out", str(out)],
        env=system.env, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((out / "pool-summary.json").read_text())
    assert summary["complete"]
    budget = load_config(SMOKE).budget
    for run, ref in zip(summary["runs"], (smoke_reference, ref1)):
        assert run["namespace"] == f"/thrower_v0_gat_local_s{run['seed']}"
        assert run["returncode"] == 0 and run["robots_trained"] == budget
        assert run["jobs_from_pool"] == budget  # each robot trained once
        assert (tmp_path / run["output_dir"] / "generations.jsonl").read_text() == \
            (ref / "generations.jsonl").read_text()
        assert f"results in {run['output_dir']}" in done.stdout
    pool = summary["pool"]
    assert pool["workers"] == 2 and 0 < pool["busy_fraction"] <= 1
    assert "busy " in done.stdout.splitlines()[-1], done.stdout
    print(f"\n{done.stdout.splitlines()[-1]}")
