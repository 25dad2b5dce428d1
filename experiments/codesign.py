"""The co-design experiment: every method x seed on a task, each run on the system of nodes.

Each run is `scripts/run_system.py` (simulator bridge + evolution manager + one trainer worker
per core, each its own process, discovery on this machine only) with the reduced protocol of
config/bench.yaml. Runs go seed by seed, so a stopped experiment leaves whole seeds behind;
started again, it skips finished runs and resumes an unfinished one from its checkpoint.

    python experiments/codesign.py --task Thrower-v0 --out runs/bench
    python experiments/summarize_codesign.py runs/bench --out results/codesign

Create OUT/HOLD to hold the next run back (remove it to go on). Each run folder gets
driver.json: the command, the exit code and the run's wall time.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from codesign_ros.fsutil import atomic_write_json
from codesign_ros.policies import METHODS

ROOT = Path(__file__).resolve().parent.parent


def _wait_while_held(hold: Path) -> None:
    """Wait, between runs, while the file HOLD exists.

    HOLD means a benchmark or a test run wants the cores; a run is never paused in the middle,
    so its wall time stays a measurement.
    """
    if hold.exists():
        print(f"[codesign] {hold} exists: waiting until it is removed", flush=True)
    while hold.exists():
        time.sleep(5)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="Thrower-v0")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--config", default=str(ROOT / "config" / "bench.yaml"))
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="trainer workers per run (default: one per core)")
    ap.add_argument("--domain", default=os.environ.get("ROS_DOMAIN_ID", "61"),
                    help="ROS_DOMAIN_ID of the runs")
    ap.add_argument("--out", default="runs/bench")
    args = ap.parse_args(argv)
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    failed = 0
    for seed in map(int, args.seeds.split(",")):
        for method in args.methods.split(","):
            out = Path(args.out) / args.task / f"{method}-seed{seed}"
            done = out / "driver.json"
            if done.exists() and json.loads(done.read_text())["returncode"] == 0:
                print(f"[codesign] {out}: finished before; skipped", flush=True)
                continue
            _wait_while_held(Path(args.out) / "HOLD")
            cmd = [sys.executable, str(ROOT / "scripts" / "run_system.py"), "--config",
                   args.config, "--task", args.task, "--method", method, "--seed", str(seed),
                   "--out", str(out), "--workers", str(args.workers)]
            print(f"[codesign] {' '.join(cmd)}", flush=True)
            start = time.monotonic()
            code = subprocess.call(cmd, env=env)
            wall = time.monotonic() - start
            out.mkdir(parents=True, exist_ok=True)
            atomic_write_json(done, {"command": cmd, "returncode": code, "wall_s": round(wall, 1),
                                     "workers": args.workers, "cpus": os.cpu_count(),
                                     "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
            print(f"[codesign] {method} seed {seed}: exit {code} after {wall:.0f} s", flush=True)
            failed += code != 0
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
