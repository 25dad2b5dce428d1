"""Remote simulator bridge vs in-process simulation: PPO wall time for the same robot and budget.

The same robot (5x5 on Thrower-v0) is trained with the same seed and PPO budget twice per
round, once with EvoGym in this process and once through a simulator_bridge process (one
message each way per batched step of 4 environments); the results are identical, so the ratio
is the price of the wire. After an untimed warm-up through the bridge, rounds alternate the
order; the ratio of the medians is reported.

DDS runs as the nodes run it, on UDP only (codesign_ros/data/fastdds_udp.xml), this
process included; with ``--fastdds-defaults``, on Fast DDS's own defaults (shared memory between
the processes of a host), to compare the two wires' ratios.

    python bench/bench_bridge.py [--updates 6] [--rounds 3] [--method mlp] [--fastdds-defaults]
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from _system import Nodes

BODY = np.array([[3, 3, 3, 3, 3], [3, 3, 3, 3, 3], [3, 3, 0, 3, 3], [3, 3, 0, 3, 3],
                 [3, 3, 0, 3, 3]])


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--method", default="mlp")
    ap.add_argument("--fastdds-defaults", action="store_true",
                    help="Fast DDS's own transports (shared memory), not the nodes' UDP")
    args = ap.parse_args(argv)
    transports = {"FASTRTPS_DEFAULT_PROFILES_FILE": ""} if args.fastdds_defaults else {}
    nodes = Nodes(Path(tempfile.mkdtemp(prefix="bench_bridge_")), domain=71, **transports)
    nodes.use_here()  # this process on the nodes' transports too (before rclpy.init)
    import rclpy
    import torch

    from codesign_ros.nodes.sim_client import BridgeClient, RemoteEnvs
    from codesign_ros.policies import make_actor_critic
    from codesign_ros.ppo import PPOConfig, train_ppo
    from codesign_ros.simulation import LocalEnvs
    torch.set_num_threads(1)
    cfg = PPOConfig(num_updates=args.updates, eval_interval=1000)
    nodes.start("bridge", "simulator_bridge", "bridge_name:=bench", "evaluate_best:=false")
    nodes.wait_log("bridge", "ready on")
    rclpy.init()
    client = BridgeClient("bench_client", ["bench"])
    times = {"local": [], "bridge": []}
    fitness = {}
    try:
        # warm-up, untimed: the bridge's first session pays its imports and first env build
        warm = make_actor_critic(args.method, BODY, "Thrower-v0", seed=0)
        train_ppo(warm, "Thrower-v0", PPOConfig(num_updates=1, eval_interval=1000), seed=0,
                  make_envs=lambda spec: RemoteEnvs(client, spec, robot_id=0))
        for r in range(args.rounds):
            order = ("local", "bridge") if r % 2 == 0 else ("bridge", "local")
            for where in order:
                make = LocalEnvs if where == "local" else \
                    (lambda spec: RemoteEnvs(client, spec, robot_id=0))
                model = make_actor_critic(args.method, BODY, "Thrower-v0", seed=0)
                t0 = time.perf_counter()
                res = train_ppo(model, "Thrower-v0", cfg, seed=0, make_envs=make)
                times[where].append(time.perf_counter() - t0)
                fitness.setdefault(where, res.fitness)
    finally:
        client.destroy()
        rclpy.try_shutdown()
        nodes.stop()
    assert fitness["local"] == fitness["bridge"], fitness  # the same science, bit for bit
    local, bridge = statistics.median(times["local"]), statistics.median(times["bridge"])
    return {"method": args.method, "updates": args.updates, "env_steps": cfg.total_steps,
            "transport": "fastdds-defaults" if args.fastdds_defaults else "nodes (UDP)",
            "local_s": [round(t, 2) for t in times["local"]],
            "bridge_s": [round(t, 2) for t in times["bridge"]],
            "ratio": round(bridge / local, 3), "fitness": fitness["local"]}


if __name__ == "__main__":
    r = main()
    print(json.dumps(r, indent=1))
    print(f"bridge / in-process PPO wall time: {r['ratio']:.3f} (target <= 1.3)")
