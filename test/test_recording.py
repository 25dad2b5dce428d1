"""Rollout recordings (recording.py): MCAP in the ROS 2 profile, written and read back."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Point
from mcap.reader import make_reader
from std_msgs.msg import ColorRGBA, Float32MultiArray, MultiArrayDimension, String, UInt8MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from codesign_ros.nodes.recording import (
    VERSION_KEYS,
    RecordingError,
    RolloutRecorder,
    message_definition,
    read_recording,
    recording_metadata,
)

STEPS = 200
DT = 0.0066
META = {"task": "Walker-v0", "method": "gat-inherit", "robot_id": "g3-r7"}
SHARE = Path(sys.prefix) / "share"


def _markers(t: int) -> MarkerArray:
    out = MarkerArray()
    for v in range(25):
        m = Marker(ns="voxels", id=v, type=Marker.LINE_STRIP)
        m.header.frame_id = "world"
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(round(t * DT * 1e9), 10**9)
        m.color = ColorRGBA(r=v / 32, g=0.5, b=1.0, a=1.0)  # exact in float32
        x, y = v % 5 + 0.01 * t, float(v // 5)
        m.points = [Point(x=x + dx, y=y + dy) for dx, dy in ((0, 0), (1, 0), (1, 1), (0, 1))]
        out.markers.append(m)
    return out


def _rollout(rng) -> list[tuple[str, object, float]]:
    """(topic, message, sim_time_s) of a ~200-step rollout mixing four message types."""
    out = []
    for t in range(STEPS):
        time_s = t * DT
        features = Float32MultiArray()
        features.layout.dim = [MultiArrayDimension(label="node", size=40, stride=640),
                               MultiArrayDimension(label="feature", size=16, stride=16)]
        features.data = rng.standard_normal(640).astype(np.float32).tolist()
        out.append(("/rollout/node_features", features, time_s))
        out.append(("/rollout/voxels", _markers(t), time_s))
        out.append(("/rollout/info", String(data=f'{{"step": {t}}}'), time_s))
        if t % 20 == 0:
            body = UInt8MultiArray(data=rng.integers(0, 5, 25, dtype=np.uint8).tobytes())
            out.append(("/rollout/body", body, time_s))
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    rollout = _rollout(np.random.default_rng(7))
    path = tmp_path_factory.mktemp("rec") / "rollout.mcap"
    with RolloutRecorder(path, META) as rec:
        for topic, msg, time_s in rollout:
            rec.write(topic, msg, time_s)
    return path, rollout


def _expected(rollout):
    return [(topic, msg, round(time_s * 1e9)) for topic, msg, time_s in rollout]


def test_rollout_round_trips_topics_types_values_times_and_order(recorded):
    path, rollout = recorded
    got = read_recording(path)
    assert len(got) == len(rollout)
    for (topic, msg, stamp), (g_topic, g_msg, g_stamp) in zip(_expected(rollout), got):
        assert (g_topic, type(g_msg), g_stamp) == (topic, type(msg), stamp)
        assert g_msg == msg
    stamps = [s for _, _, s in got]
    assert stamps == sorted(stamps) and stamps[-1] == round((STEPS - 1) * DT * 1e9)


def test_metadata_round_trips_with_software_versions(recorded):
    path, _ = recorded
    meta = recording_metadata(path)
    assert {k: meta[k] for k in META} == META
    for key in VERSION_KEYS:
        assert meta[key]
    assert meta["codesign_ros_version"] == __import__("codesign_ros").__version__
    assert "wall_clock_start_utc" in meta


def test_file_is_ros2_profile_mcap_in_several_chunks(recorded):
    path, _ = recorded
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert summary.statistics.chunk_count >= 4
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert types == {"/rollout/node_features": "std_msgs/msg/Float32MultiArray",
                     "/rollout/voxels": "visualization_msgs/msg/MarkerArray",
                     "/rollout/info": "std_msgs/msg/String",
                     "/rollout/body": "std_msgs/msg/UInt8MultiArray"}
    for channel in summary.channels.values():
        assert "offered_qos_profiles" in channel.metadata
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")


def test_schema_text_holds_every_dependency_once(recorded):
    path, _ = recorded
    with open(path, "rb") as fh:
        schemas = {s.name: s.data.decode() for s in make_reader(fh).get_summary().schemas.values()}
    text = schemas["visualization_msgs/msg/MarkerArray"]
    assert text.startswith((SHARE / "visualization_msgs/msg/MarkerArray.msg").read_text())
    for dep in ("visualization_msgs/Marker", "std_msgs/Header", "builtin_interfaces/Time",
                "geometry_msgs/Pose", "geometry_msgs/Point", "std_msgs/ColorRGBA",
                "visualization_msgs/UVCoordinate", "sensor_msgs/CompressedImage"):
        assert text.count(f"\n{'=' * 80}\nMSG: {dep}\n") == 1, dep
    assert "MSG: std_msgs/MultiArrayDimension" in schemas["std_msgs/msg/Float32MultiArray"]


def test_schema_text_is_laid_out_as_rosbag2_writes_it():
    header = (SHARE / "std_msgs/msg/Header.msg").read_text()
    stamp = (SHARE / "builtin_interfaces/msg/Time.msg").read_text()
    assert message_definition("std_msgs/msg/Header") == (
        f"{header}\n{'=' * 80}\nMSG: builtin_interfaces/Time\n{stamp}")
    assert message_definition("std_msgs/msg/String") == (
        SHARE / "std_msgs/msg/String.msg").read_text()


def test_truncated_file_raises_naming_the_file_and_the_fault(recorded, tmp_path):
    path, _ = recorded
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match=r"cut\.mcap.*truncated.*allow_truncated=True"):
        read_recording(cut)


def test_truncated_file_gives_the_messages_of_its_complete_chunks(recorded, tmp_path):
    path, rollout = recorded
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    got = read_recording(cut, allow_truncated=True)
    assert 0 < len(got) < len(rollout)
    assert [(t, m, s) for t, m, s in got] == _expected(rollout)[: len(got)]
    assert recording_metadata(cut)["robot_id"] == "g3-r7"


def test_random_bytes_are_not_an_mcap_file(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(RecordingError, match=r"junk\.mcap.*not an MCAP file"):
        read_recording(junk)
    with pytest.raises(RecordingError, match=r"junk\.mcap"):
        recording_metadata(junk)


def test_garbage_after_the_magic_is_corrupt(recorded, tmp_path):
    path, _ = recorded
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(path.read_bytes()[:8] + b"\xff" * 64 + np.random.default_rng(1).bytes(4096))
    with pytest.raises(RecordingError, match=r"bad\.mcap.*corrupt"):
        read_recording(bad)


def test_flipped_byte_inside_a_chunk_is_corrupt(recorded, tmp_path):
    path, _ = recorded
    data = bytearray(path.read_bytes())
    with open(path, "rb") as fh:
        chunk = min(make_reader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"flipped\.mcap.*corrupt"):
        read_recording(bad, allow_truncated=True)


def test_empty_and_missing_files_raise(tmp_path):
    (tmp_path / "empty.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match=r"empty\.mcap.*empty"):
        read_recording(tmp_path / "empty.mcap")
    with pytest.raises(RecordingError, match=r"nothere\.mcap"):
        read_recording(tmp_path / "nothere.mcap")


def test_recording_killed_mid_rollout_is_readable_up_to_its_last_chunk(tmp_path):
    path = tmp_path / "killed.mcap"
    script = textwrap.dedent(f"""
        import os
        from std_msgs.msg import Float32MultiArray
        from codesign_ros.nodes.recording import RolloutRecorder
        rec = RolloutRecorder({str(path)!r}, {{"task": "Walker-v0"}})
        for t in range(300):
            rec.write("/features", Float32MultiArray(data=[float(t)] * 2000), t * 0.01)
        os._exit(0)  # dies like a killed worker: no close(), no footer
    """)
    subprocess.run([sys.executable, "-c", script], check=True, timeout=120)
    with pytest.raises(RecordingError, match="truncated"):
        read_recording(path)
    got = read_recording(path, allow_truncated=True)
    assert 0 < len(got) < 300
    assert [m.data[0] for _, m, _ in got] == [float(t) for t in range(len(got))]


def test_one_topic_carries_one_type_and_metadata_is_text(tmp_path):
    with pytest.raises(TypeError, match="str to str"):
        RolloutRecorder(tmp_path / "m.mcap", {"seed": 3})
    with pytest.raises(ValueError, match="set by the recorder"):
        RolloutRecorder(tmp_path / "m.mcap", {"torch_version": "1.0"})
    with RolloutRecorder(tmp_path / "t.mcap", {}) as rec:
        rec.write("/a", String(data="x"), 0.0)
        with pytest.raises(TypeError, match="std_msgs/msg/String"):
            rec.write("/a", Float32MultiArray(), 0.1)
        with pytest.raises(ValueError, match="sim_time_s"):
            rec.write("/a", String(), -1.0)
    assert [(t, m.data) for t, m, _ in read_recording(tmp_path / "t.mcap")] == [("/a", "x")]
