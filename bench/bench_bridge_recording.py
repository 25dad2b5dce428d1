"""What recording an evaluation to MCAP costs the simulator bridge, per evaluation step.

The bridge node runs in this process (rclpy on a private domain, localhost discovery) and plays
the same robot's deterministic episode over and over, recording on and off in alternation (the
order swapped every round, so drift on a shared machine hits both alike). Each episode is timed
from on_evaluate to its last on_eval_step: the policy, the simulator step, building and
publishing the six shown messages, and with recording the MCAP writes (serialize, zstd chunks,
file) and the file's creation and finish. The ratio is median time per step on / off.

    python bench/bench_bridge_recording.py [--task Thrower-v0] [--method gat-local] [--rounds 5]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
import torch  # noqa: E402
from std_msgs.msg import UInt8MultiArray  # noqa: E402

from codesign_ros import weights  # noqa: E402
from codesign_ros.nodes.simulator_bridge import SimulatorBridge  # noqa: E402
from codesign_ros.policies import make_actor_critic  # noqa: E402

BODY = np.array([[3, 3, 3, 3, 3],
                 [3, 3, 3, 3, 3],
                 [3, 3, 0, 3, 3],
                 [3, 3, 0, 3, 3],
                 [3, 3, 0, 3, 3]])


def episode(bridge: SimulatorBridge, blob: UInt8MultiArray) -> tuple[float, int]:
    t0 = time.perf_counter()
    bridge.on_evaluate(blob)
    steps = 0
    while bridge.player.current is not None:
        bridge.on_eval_step()
        steps += 1
    return time.perf_counter() - t0, steps


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="Thrower-v0")
    ap.add_argument("--method", default="gat-local")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    model = make_actor_critic(args.method, BODY, args.task, seed=0)
    msg = UInt8MultiArray()
    msg.data = weights.to_bytes(model, {"robot_id": 7, "generation": 1, "fitness": "0.5",
                                        "parent": "", "run_seed": 0, "eval_seed": 3,
                                        "action_mode": "centered"})
    with tempfile.TemporaryDirectory() as tmp:
        rclpy.init(args=["bench", "--ros-args", "-p", "evaluate_best:=false",
                         "-p", f"record_dir:={tmp}"])
        bridge = SimulatorBridge()
        try:
            per_step = {True: [], False: []}
            recordings = bridge.player.recordings
            episode(bridge, msg)  # warm-up: imports, first env, marker cache
            for r in range(args.rounds):
                for record in ((True, False) if r % 2 == 0 else (False, True)):
                    bridge.player.recordings = recordings if record else None
                    seconds, steps = episode(bridge, msg)
                    per_step[record].append(seconds / steps)
            size = sum(f.stat().st_size for f in os.scandir(tmp)) / max(1, len(os.listdir(tmp)))
        finally:
            bridge.destroy_node()
            rclpy.try_shutdown()
    on, off = statistics.median(per_step[True]), statistics.median(per_step[False])
    out = {"task": args.task, "method": args.method, "steps_per_episode": steps,
           "rounds": args.rounds, "ms_per_step_recording_off": 1e3 * off,
           "ms_per_step_recording_on": 1e3 * on, "extra_ms_per_step": 1e3 * (on - off),
           "ratio_on_off": on / off, "mcap_bytes_per_episode": size}
    print(f"{args.task} / {args.method}, {steps} steps per evaluation, {args.rounds} rounds: "
          f"{1e3 * off:.3f} ms/step unrecorded, {1e3 * on:.3f} ms/step recorded "
          f"(+{1e3 * (on - off):.3f} ms); ratio recorded / unrecorded {on / off:.3f}; "
          f"{size / 1e3:.0f} kB per recording")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
