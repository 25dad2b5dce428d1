"""Rerun view of an MCAP rollout the simulator bridge recorded (``replay --rerun``).

It reads ROS messages (MarkerArray, Float32MultiArray, String), so it lives here with the nodes;
the run views of ``codesign_ros.viz`` need no ROS.
"""
from __future__ import annotations

import json
import uuid
from pathlib import Path

import numpy as np
import rerun as rr

from ..viz import Z_LINES, blueprint, open_stream
from .recording import read_recording, recording_metadata
from .views import from_matrix


def marker_mesh(marker) -> tuple[rr.Mesh3D | None, bytes]:
    """Return a TRIANGLE_LIST marker as a Mesh3D, and a key of its geometry and colours.

    The Mesh3D has the marker's per-vertex (or single) colour; equal keys mean the same
    drawing.
    """
    pts = np.array([(p.x, p.y, p.z) for p in marker.points], dtype=np.float32).reshape(-1, 3)
    n = len(pts) - len(pts) % 3
    if n == 0:
        return None, b""
    if len(marker.colors) >= n:
        rgba = np.array([(c.r, c.g, c.b, c.a) for c in marker.colors[:n]])
    else:
        c = marker.color
        rgba = np.tile([c.r, c.g, c.b, c.a], (n, 1))
    colors = np.round(np.clip(rgba, 0, 1) * 255).astype(np.uint8)
    mesh = rr.Mesh3D(vertex_positions=pts[:n],
                     triangle_indices=np.arange(n, dtype=np.uint32).reshape(-1, 3),
                     vertex_colors=colors)
    return mesh, pts[:n].tobytes() + colors.tobytes()


def show_recording(path, spawn: bool = False, save: str | None = None) -> Path | None:
    """Log an MCAP rollout recorded from the simulator bridge's topics to Rerun.

    Topics by their last part (any namespace; recording.read_recording decodes them):
    markers (MarkerArray, a TRIANGLE_LIST per object) -> rollout/<name>/<object> Mesh3D;
    points [node, (x, y)] and edges [edge, (src, dst, dx, dy)] -> rollout/<name>/graph;
    step (sim_step JSON) -> reward and episode return; actions [actuator] -> actions.
    <name> is robot_<robot_id> of the file's metadata (else the file's stem). Timelines:
    "sim_time" = the message's log time (simulated time), "step" = the step JSON's t.

    Writes ``save`` (an .rrd), streams to a spawned viewer with ``spawn``; with neither it
    writes <path without .mcap>.rrd. Returns the .rrd written, or None.
    """
    path = Path(path)
    messages = read_recording(path)
    meta = recording_metadata(path)
    if save is None and not spawn:
        save = path.with_suffix(".rrd")
    rrd = None if save is None else Path(save)
    rid = str(uuid.uuid5(uuid.NAMESPACE_URL, path.resolve().as_uri()))
    rec = open_stream(rid, "spawn" if spawn else "save", rrd, None)
    name = f"robot_{meta['robot_id']}" if meta.get("robot_id") else path.stem
    root = f"rollout/{name}"
    try:
        rec.send_recording_name(path.name)
        rec.send_property("codesign_ros", rr.AnyValues(**meta))
        rec.send_blueprint(blueprint(None, f"{root}/robot"), make_active=True,
                           make_default=True)
        steps: dict[int, int] = {}
        for m in messages:
            if m.topic.rsplit("/", 1)[-1] == "step":
                steps[m.log_time_ns] = int(json.loads(m.message.data).get("t", 0))
        points: np.ndarray | None = None
        drawn: dict[str, bytes] = {}           # the bridge re-sends the fixed ground each step
        for m in messages:
            leaf = m.topic.rsplit("/", 1)[-1]
            rec.reset_time()
            rec.set_time("sim_time", duration=np.timedelta64(m.log_time_ns, "ns"))
            if m.log_time_ns in steps:
                rec.set_time("step", sequence=steps[m.log_time_ns])
            if leaf == "markers":
                for marker in m.message.markers:
                    entity = f"{root}/{marker.ns or marker.id}"
                    mesh, key = marker_mesh(marker)
                    if mesh is not None and drawn.get(entity) != key:
                        rec.log(entity, mesh)
                        drawn[entity] = key
            elif leaf == "points":
                points = from_matrix(m.message)
                rec.log(f"{root}/points", rr.Points3D(
                    np.c_[points, np.full(len(points), Z_LINES)], radii=0.004,
                    colors=(40, 40, 40)))
            elif leaf == "edges" and points is not None:
                edges = from_matrix(m.message)
                src, dst = edges[:, 0].astype(int), edges[:, 1].astype(int)
                ok = (src < len(points)) & (dst < len(points))
                strips = np.full((int(ok.sum()), 2, 3), Z_LINES, dtype=np.float32)
                strips[:, 0, :2], strips[:, 1, :2] = points[src[ok]], points[dst[ok]]
                rec.log(f"{root}/graph", rr.LineStrips3D(strips, radii=0.002,
                                                         colors=(60, 60, 60)))
            elif leaf == "step":
                data = json.loads(m.message.data)
                rec.log(f"{root}/reward", rr.Scalars(float(data.get("reward", 0.0))))
                rec.log(f"{root}/return", rr.Scalars(float(data.get("episode_return", 0.0))))
            elif leaf == "actions":
                rec.log(f"{root}/actions", rr.Scalars(from_matrix(m.message).ravel()))
        rec.flush(timeout_sec=60.0)
    finally:
        rec.disconnect()
    return rrd
