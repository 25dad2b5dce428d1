"""One pool, many runs: a grid of co-design runs at once, served by one pool of trainer workers.

Every run (task x method x seed) is an evolution manager in a namespace of its own with its own
run folder; W trainer workers, started with ``runs:=<every run's namespace>``, serve them all,
each taking its next job from the run with the most queued jobs. Every node is its own process
on one ROS domain, discovery on this machine only. The script waits for every manager to
finish, stops every process it started by PID (SIGINT, then SIGKILL), and prints each run's
folder and the pool's busy fraction; OUT/pool-summary.json holds the same.

    python experiments/pool.py --tasks Thrower-v0 --methods mlp,gat-local --seeds 0,1 \
        --workers 2 --out runs/pool

Started again on the same OUT, finished runs end at once and unfinished ones resume from
their checkpoints. Each run's result is its single-process result: a job's result depends
only on the job, not on the worker or the other runs.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import time
from pathlib import Path

from codesign_ros.fsutil import atomic_write_json
from codesign_ros.nodes.processes import NodeProcesses
from codesign_ros.policies import METHODS
from codesign_ros.pool import pool_stats

ROOT = Path(__file__).resolve().parent.parent


def namespace(task: str, method: str, seed: int) -> str:
    """Return the run's ROS namespace, e.g. /thrower_v0_gat_local_s0 ([a-z0-9_] only)."""
    return "/" + re.sub(r"[^a-z0-9]+", "_", f"{task}_{method}_s{seed}".lower())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="Thrower-v0")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--config", default=str(ROOT / "config" / "bench.yaml"))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="trainer workers in the pool (default: one per core)")
    ap.add_argument("--domain", default=os.environ.get("ROS_DOMAIN_ID", "62"),
                    help="ROS_DOMAIN_ID of the pool and its runs")
    ap.add_argument("--rerun", default="save", help="the managers' rerun parameter")
    ap.add_argument("--out", default="runs/pool")
    args = ap.parse_args(argv)
    out = Path(args.out)
    runs = [{"task": task, "method": method, "seed": int(seed),
             "namespace": namespace(task, method, int(seed)),
             "output_dir": str(out / task / f"{method}-seed{seed}")}
            for task in args.tasks.split(",") for method in args.methods.split(",")
            for seed in args.seeds.split(",")]
    if len({r["namespace"] for r in runs}) != len(runs):
        ap.error("a task, method or seed is given twice")
    nodes = NodeProcesses(out / "pool" / "logs", args.domain)
    interrupted = []
    signal.signal(signal.SIGTERM, lambda *_: interrupted.append(True))
    stats_files = [out / "pool" / f"worker{i + 1}.json" for i in range(args.workers)]
    for f in stats_files:  # a previous pool's
        f.unlink(missing_ok=True)
    started = time.monotonic()
    try:
        for r in runs:
            name = r["namespace"][1:]
            proc = nodes.start(name, "evolution_manager", f"task:={r['task']}",
                               f"method:={r['method']}", f"config:={args.config}",
                               f"seed:={r['seed']}", f"output_dir:={r['output_dir']}",
                               f"rerun:={args.rerun}", remaps=(f"__ns:={r['namespace']}",))
            print(f"[pool] run {r['namespace']} (pid {proc.pid}): {r['task']} / {r['method']}, "
                  f"seed {r['seed']} -> {r['output_dir']}", flush=True)
        every = ",".join(r["namespace"] for r in runs)
        for i, f in enumerate(stats_files):
            proc = nodes.start(f"worker{i + 1}", "trainer_worker", f"worker_name:=worker{i + 1}",
                               f"runs:={every}", f"stats_file:={f}")
            print(f"[pool] worker{i + 1} (pid {proc.pid}) serves all {len(runs)} runs",
                  flush=True)
        pending = {r["namespace"]: r for r in runs}
        while pending and not interrupted:
            time.sleep(1.0)
            for ns, r in list(pending.items()):
                code = nodes.procs[ns[1:]].poll()
                if code is not None:
                    r["returncode"], r["wall_s"] = code, round(time.monotonic() - started, 1)
                    del pending[ns]
                    print(f"[pool] run {ns}: exit {code} after {r['wall_s']:.0f} s "
                          f"({len(runs) - len(pending)}/{len(runs)} done)", flush=True)
            for i in range(args.workers):
                code = nodes.procs[f"worker{i + 1}"].poll()
                if code is not None and pending:
                    print(f"[pool] worker{i + 1} exited with {code}; see its log", flush=True)
                    pending = {}  # the pool is broken: stop
                    interrupted.append(True)
    except KeyboardInterrupt:
        interrupted.append(True)
    finally:
        for name in nodes.stop_all(timeout=30):
            print(f"[pool] {name} did not stop in 30 s; killed pid {nodes.procs[name].pid}")
        print(f"[pool] stopped {len(nodes.procs)} processes")
    stats = [json.loads(f.read_text()) for f in stats_files if f.exists()]
    pool = pool_stats(stats)
    for r in runs:
        summary = Path(r["output_dir"]) / "summary.json"
        r["robots_trained"] = (json.loads(summary.read_text())["robots_trained"]
                               if summary.exists() else None)
        r["jobs_from_pool"] = pool["jobs_by_run"].get(r["namespace"], 0)
        r.setdefault("returncode", None)
        print(f"[pool] {r['namespace']}: exit {r['returncode']}, {r['robots_trained']} robots "
              f"trained; results in {r['output_dir']}")
    print(f"[pool] {pool['workers']} workers served {pool['jobs_served']} jobs: busy "
          f"{pool['busy_fraction']:.1%} of their lives, {pool['window_busy_fraction']:.1%} from "
          f"the first claim to the last result ({pool['window_s']:.0f} s)", flush=True)
    failed = interrupted or len(stats) < args.workers or any(r["returncode"] != 0 for r in runs)
    atomic_write_json(out / "pool-summary.json", {
        "command": [sys.executable, __file__, *(sys.argv[1:] if argv is None else argv)],
        "config": args.config, "workers": args.workers,
        "cpus": os.cpu_count(), "wall_s": round(time.monotonic() - started, 1),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "complete": not failed,
        "runs": runs, "pool": pool})
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
