"""Cost of recording one rollout step to MCAP (recording.py), in microseconds per step.

A typical step of a 5x5 robot: a MarkerArray of 25 voxel polygons (closed LINE_STRIPs of 5
points, coloured by material), a Float32MultiArray of 40x16 node features, and a String of
step info. Building the messages is timed apart from writing them (serialize + chunk + zstd).

    python bench/bench_recording.py
"""
from __future__ import annotations

import json
import os
import tempfile
import time
from array import array

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Float32MultiArray, MultiArrayDimension, String
from visualization_msgs.msg import Marker, MarkerArray

from codesign_ros.nodes.recording import CompressionType, RolloutRecorder

STEPS = 300
DT = 0.0066  # EvoGym's default control step, s
NODES, FEATURES = 40, 16


def make_step(t: int, rng) -> tuple[MarkerArray, Float32MultiArray, String]:
    markers = MarkerArray()
    for v in range(25):
        x, y = v % 5 + 0.01 * t, v // 5
        m = Marker(ns="voxels", id=v, type=Marker.LINE_STRIP, action=Marker.ADD)
        m.header.frame_id = "world"
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(round(t * DT * 1e9), 10**9)
        m.scale.x = 0.02
        m.color = ColorRGBA(r=0.2, g=0.4, b=0.8, a=1.0)
        m.pose.orientation.w = 1.0
        m.points = [Point(x=x + dx, y=y + dy) for dx, dy in
                    ((0, 0), (1, 0), (1, 1), (0, 1), (0, 0))]
        markers.markers.append(m)
    features = Float32MultiArray()
    features.layout.dim = [MultiArrayDimension(label="node", size=NODES, stride=NODES * FEATURES),
                           MultiArrayDimension(label="feature", size=FEATURES, stride=FEATURES)]
    features.data = array("f", rng.standard_normal(NODES * FEATURES, dtype=np.float32).tobytes())
    info = String(data=json.dumps({"step": t, "reward": 0.01 * t, "done": False}))
    return markers, features, info


def main() -> dict:
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    steps = [make_step(t, rng) for t in range(STEPS)]
    out = {"build_us_per_step": 1e6 * (time.perf_counter() - t0) / STEPS}
    with tempfile.TemporaryDirectory() as tmp:
        for name, compression in (("zstd", CompressionType.ZSTD), ("lz4", CompressionType.LZ4),
                                  ("none", CompressionType.NONE)):
            best = float("inf")
            for _ in range(3):
                path = os.path.join(tmp, f"{name}.mcap")
                t0 = time.perf_counter()
                with RolloutRecorder(path, {"bench": "1"}, compression=compression) as rec:
                    for t, (markers, features, info) in enumerate(steps):
                        rec.write("/rollout/voxels", markers, t * DT)
                        rec.write("/rollout/node_features", features, t * DT)
                        rec.write("/rollout/info", info, t * DT)
                best = min(best, time.perf_counter() - t0)
            out[f"write_us_per_step_{name}"] = 1e6 * best / STEPS
            out[f"file_kb_{name}"] = os.path.getsize(path) / 1024
    return {k: round(v, 1) for k, v in out.items()}


if __name__ == "__main__":
    print(json.dumps(main(), indent=1))
