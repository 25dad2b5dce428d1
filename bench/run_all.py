"""Run every benchmark in bench/ and print one table of ratios (all measured in this run)."""
from __future__ import annotations

import json
import platform
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import bench_gat  # noqa: E402
import bench_ppo  # noqa: E402


def main():
    print(f"machine: {platform.node()}, {platform.machine()}, "
          f"{len(__import__('os').sched_getaffinity(0))} cores available, Python "
          f"{platform.python_version()}", flush=True)
    gat = bench_gat.main()
    ppo = bench_ppo.main(sys.argv[1:])
    rows = [
        ("PPO wall / bare sim, MLP (Thrower-v0)", ppo["mlp_ratio"], "<= 1.15"),
        ("PPO wall / bare sim, GAT (Thrower-v0)", ppo["gat-local_ratio"], "<= 1.3"),
    ]
    for b in (4, 128, 512):
        r = gat[f"batch_{b}"]
        rows.append((f"GATConv / dense GAT, fwd+bwd, batch {b}", r["fwd_bwd_speedup"],
                     f"max |diff| {r['max_abs_diff']:.1e}"))
    print()
    print(f"{'benchmark':48s} {'ratio':>8s}  note")
    for name, ratio, note in rows:
        print(f"{name:48s} {ratio:8.3f}  {note}")
    print()
    print(json.dumps({"gat": gat, "ppo": ppo}, indent=1))


if __name__ == "__main__":
    main()
