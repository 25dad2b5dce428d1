"""Soak: 8 trainer workers on this machine for 10 minutes, run after run, with short leases.

Runs of config/smoke.yaml (30 robots, population 6; seeds 0, 1, 2, ...) follow each other on
one ROS domain: a manager per run, the same 8 workers serving them all (each run has its own run
id; the workers go from one to the next by themselves). Leases are 3 s, so a worker starved of
CPU (8 workers on 2 cores) loses its lease now and then and the job is leased again. At the end
every finished run is compared with its single-process run (2 at a time).

    python bench/bench_soak.py [--minutes 10] [--workers 8]

Prints robots trained per minute, leases expired, jobs re-leased, the managers' peak memory
(VmHWM) and whether every run's generations.jsonl equals the single-process run's.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import re
import signal
import tempfile
import time
from pathlib import Path

from _system import Nodes

ROOT = Path(__file__).resolve().parents[1]
CONFIG = str(ROOT / "config" / "smoke.yaml")
ROBOTS, POPULATION, LEASE_S = 30, 6, 3.0


def _peak_kib(pid: int) -> int | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    m = re.search(r"VmHWM:\s+(\d+) kB", text)
    return int(m.group(1)) if m else None


def reference(args: tuple[int, str]) -> str:
    """generations.jsonl of the single-process run of seed ``seed``."""
    seed, out = args
    from codesign_ros.config import load_config
    from codesign_ros.evolution import run_codesign
    run_codesign(load_config(CONFIG, seed=seed, robots=ROBOTS, population_size=POPULATION),
                 out)
    return (Path(out) / "generations.jsonl").read_text()


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=8)
    ap.add_argument("--domain", type=int, default=77)
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_soak_"))
    nodes = Nodes(tmp / "logs", args.domain)
    runs, peaks, trained = [], [], 0
    start = time.monotonic()
    try:
        for i in range(args.workers):
            nodes.start(f"w{i}", "trainer_worker", f"worker_name:=w{i}", "poll_period_s:=0.2")
        seed = 0
        while time.monotonic() - start < 60 * args.minutes:
            out = tmp / f"run{seed}"
            manager = nodes.start(f"manager{seed}", "evolution_manager", f"config:={CONFIG}",
                                  f"seed:={seed}", f"robots:={ROBOTS}",
                                  f"population_size:={POPULATION}", f"output_dir:={out}",
                                  f"lease_timeout_s:={LEASE_S}", "rerun:=off")
            peak = 0
            while manager.poll() is None and time.monotonic() - start < 60 * args.minutes:
                peak = max(peak, _peak_kib(manager.pid) or 0)
                time.sleep(0.5)
            if manager.poll() is None:  # out of time mid-run: stop it (it saves), uncounted
                manager.send_signal(signal.SIGINT)
                manager.wait(timeout=30)
                trained += len(re.findall("trained by", nodes.log(f"manager{seed}")))
                break
            if manager.returncode != 0:
                raise RuntimeError(f"manager failed; see {nodes.log_path(f'manager{seed}')}")
            peaks.append(peak)
            runs.append((seed, out))
            trained += len(re.findall("trained by", nodes.log(f"manager{seed}")))
            seed += 1
        elapsed = time.monotonic() - start
    finally:
        killed = nodes.stop_all(timeout=30)
    logs = "".join(nodes.log(f"manager{s}") for s in range(len(runs) + 1)
                   if nodes.log_path(f"manager{s}").exists())
    with mp.get_context("spawn").Pool(2) as pool:
        refs = pool.map(reference, [(s, str(tmp / f"ref{s}")) for s, _ in runs])
    same = [ref == (out / "generations.jsonl").read_text() for (_, out), ref in zip(runs, refs)]
    return {
        "workers": args.workers, "minutes": round(elapsed / 60, 2), "runs_finished": len(runs),
        "robots_trained": trained, "robots_per_minute": round(trained / (elapsed / 60), 1),
        "leases_expired": logs.count("expired ("),
        "jobs_re_leased": len(re.findall(r"\(attempt [2-9]\d*\)", logs)),
        "manager_peak_mib": round(max(peaks) / 1024, 1) if peaks else None,
        "results_equal_single_process": all(same) and bool(same),
        "runs_equal": f"{sum(same)}/{len(same)}", "needed_sigkill": killed,
    }


if __name__ == "__main__":
    r = main()
    print(json.dumps(r, indent=1))
