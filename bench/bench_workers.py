"""Two trainer workers vs one on this machine: robots trained per hour by the real system.

The same run (config/bench_workers.yaml: 12 robots, the same PPO budget each) is done by
manager + 1 worker and by manager + 2 workers, each node its own process. Throughput counts
from the first job leased to the run's end (the manager's own log timestamps), so start-up
and DDS discovery are left out and the generation barriers are left in.

    python bench/bench_workers.py
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from _system import Nodes

CONFIG = str(Path(__file__).resolve().parents[1] / "config" / "bench_workers.yaml")


def run(workers: int, tmp: Path, domain: int) -> dict:
    nodes = Nodes(tmp / f"w{workers}", domain)
    out = tmp / f"run{workers}"
    try:
        manager = nodes.start("manager", "evolution_manager", f"config:={CONFIG}",
                              f"output_dir:={out}")
        for i in range(workers):
            nodes.start(f"w{i}", "trainer_worker", f"worker_name:=w{i}", "poll_period_s:=0.2")
        if manager.wait(timeout=1800) != 0:
            raise RuntimeError(f"manager failed; see {nodes.log_path('manager')}")
    finally:
        nodes.stop()
    first = nodes.stamps("manager", "leased job")[0]
    end = nodes.stamps("manager", "run finished")[-1]
    robots = len(nodes.stamps("manager", "trained by"))
    return {"workers": workers, "robots": robots, "seconds": round(end - first, 2),
            "robots_per_hour": round(3600 * robots / (end - first), 1),
            "generations": (out / "generations.jsonl").read_text()}


def main(argv=None) -> dict:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_workers_"))
    one = run(1, tmp, 72)
    two = run(2, tmp, 73)
    same = one.pop("generations") == two.pop("generations")
    return {"cores": len(os.sched_getaffinity(0)), "one": one, "two": two,
            "same_results": same,
            "speedup": round(two["robots_per_hour"] / one["robots_per_hour"], 3)}


if __name__ == "__main__":
    r = main()
    print(json.dumps(r, indent=1))
    print(f"two workers / one, robots per hour: {r['speedup']:.3f} (target >= 1.8)")
