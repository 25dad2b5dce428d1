"""Weight blob round trip manager -> worker -> manager over Fast DDS: median latency.

Two processes on a private domain: this one plays the manager (publishes a safetensors blob
on /codesign/job_weights with the manager's QoS and waits for it on /codesign/results), a
child plays the worker (checks the blob's sha256 as a worker does, then sends it back). Blobs
of 100 KB and 1 MB (an actor-critic's tensors padded to size), 30 round trips each. Both run
DDS as the nodes do (UDP only, codesign_ros/data/fastdds_udp.xml), or with
``--fastdds-defaults`` on Fast DDS's own defaults (shared memory between the two).

    python bench/bench_blob.py [--trips 30] [--fastdds-defaults]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from _system import Nodes


def echo() -> None:
    """Play the worker's side: receive, verify, send back."""
    import rclpy
    from std_msgs.msg import UInt8MultiArray

    from codesign_ros.nodes.common import (
        JOB_WEIGHTS,
        LATCHED,
        RELIABLE,
        RESULTS,
        use_node_transports,
    )
    from codesign_ros.wire import check_blob
    use_node_transports()
    rclpy.init()
    node = rclpy.create_node("bench_blob_echo")
    pub = node.create_publisher(UInt8MultiArray, RESULTS, RELIABLE)

    def back(msg):
        blob = bytes(msg.data)
        check_blob(blob, 1 << 30)
        out = UInt8MultiArray()
        out.data = blob
        pub.publish(out)

    node.create_subscription(UInt8MultiArray, JOB_WEIGHTS, back, LATCHED)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        rclpy.try_shutdown()


def blob_of(size: int) -> bytes:
    from safetensors.numpy import save

    from codesign_ros.weights import data_sha256
    n = max(1, (size - 200) // 4)
    tensors = {"pad": np.random.default_rng(0).standard_normal(n).astype(np.float32)}
    meta = {"job_id": "bench", "sha256": data_sha256(save(tensors))}
    return save(tensors, metadata=meta)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trips", type=int, default=30)
    ap.add_argument("--fastdds-defaults", action="store_true",
                    help="Fast DDS's own transports (shared memory), not the nodes' UDP")
    args = ap.parse_args(argv)
    transports = {"FASTRTPS_DEFAULT_PROFILES_FILE": ""} if args.fastdds_defaults else {}
    nodes = Nodes(Path(tempfile.mkdtemp(prefix="bench_blob_")), domain=74, **transports)
    nodes.use_here()  # this process on the nodes' transports too (before rclpy.init)
    import rclpy
    from std_msgs.msg import UInt8MultiArray

    from codesign_ros.nodes.common import JOB_WEIGHTS, LATCHED, RELIABLE, RESULTS
    child = subprocess.Popen([sys.executable, __file__, "--echo"], env=nodes.env)
    rclpy.init()
    node = rclpy.create_node("bench_blob_manager")
    pub = node.create_publisher(UInt8MultiArray, JOB_WEIGHTS, LATCHED)
    got = []
    node.create_subscription(UInt8MultiArray, RESULTS, lambda m: got.append(time.perf_counter()),
                             RELIABLE)
    out = {}
    try:
        deadline = time.time() + 60
        while pub.get_subscription_count() == 0 or node.count_publishers(RESULTS) == 0:
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.time() > deadline:
                raise RuntimeError("the echo process never appeared")
        for size in (100_000, 1_000_000):
            blob = blob_of(size)
            trips = []
            for i in range(args.trips + 2):  # the first two warm up
                got.clear()
                msg = UInt8MultiArray()
                t0 = time.perf_counter()
                msg.data = blob
                pub.publish(msg)
                while not got:
                    rclpy.spin_once(node, timeout_sec=1.0)
                    if time.perf_counter() - t0 > 30:
                        raise RuntimeError("a round trip took over 30 s")
                if i >= 2:
                    trips.append(got[0] - t0)
            out[f"{size // 1000}KB"] = {
                "bytes": len(blob), "median_ms": round(1000 * statistics.median(trips), 2),
                "min_ms": round(1000 * min(trips), 2), "max_ms": round(1000 * max(trips), 2)}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        child.send_signal(2)
        child.wait(timeout=20)
    return out


if __name__ == "__main__":
    if "--echo" in sys.argv:
        echo()
    else:
        r = main(sys.argv[1:])
        print(json.dumps(r, indent=1))
        for k, v in r.items():
            print(f"blob round trip {k}: median {v['median_ms']:.2f} ms")
