"""Evaluation rollouts recorded by the simulator bridge, and played back by replay, for real:
the bridge and replay run as their own processes on Fast DDS."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
import torch
from conftest import System
from mcap.reader import make_reader
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float32MultiArray, String, UInt8MultiArray
from visualization_msgs.msg import MarkerArray

from codesign_ros import weights
from codesign_ros.envs import SIM_DT
from codesign_ros.graph import build_graph
from codesign_ros.morphology import body_hash, random_body
from codesign_ros.nodes import replay
from codesign_ros.nodes.recording import RolloutRecorder, read_recording, recording_metadata
from codesign_ros.nodes.views import from_matrix
from codesign_ros.policies import make_actor_critic
from codesign_ros.simulation import EnvSpec, LocalEnvs

NS = "/codesign/sim/rec1"
TYPES = {"markers": MarkerArray, "points": Float32MultiArray, "node_features": Float32MultiArray,
         "edges": Float32MultiArray, "actions": Float32MultiArray, "step": String}
# what CoDesign.robot_blob puts in a robot's header (evolution.py)
META = {"robot_id": 5, "generation": 2, "fitness": "0.25", "parent": 3, "run_seed": 1,
        "eval_seed": 17, "action_mode": "centered"}
SUB_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope="module")
def robot():
    body = random_body((5, 5), np.random.default_rng(21))
    return make_actor_critic("gat-local", body, "Thrower-v0", seed=4), body


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, robot):
    """A bridge process evaluates one robot sent to its evaluate topic; the file it wrote."""
    tmp = tmp_path_factory.mktemp("bridge")
    system = System(tmp)
    system.start("bridge", "simulator_bridge", "bridge_name:=rec1", "evaluate_best:=false",
                 f"record_dir:={tmp / 'rec'}")
    old = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = system.env["ROS_DOMAIN_ID"]
    context = rclpy.Context()
    context.init()
    try:
        system.wait_log("bridge", "recorded to", timeout=60)  # ready, recording on
        node = rclpy.create_node("test_send_robot", context=context)
        pub = node.create_publisher(UInt8MultiArray, f"{NS}/evaluate", 10)
        deadline = time.time() + 20
        while pub.get_subscription_count() == 0 and time.time() < deadline:
            time.sleep(0.05)
        msg = UInt8MultiArray()
        msg.data = weights.to_bytes(robot[0], META)
        pub.publish(msg)
        system.wait_log("bridge", "evaluated robot 5:", timeout=60)
        node.destroy_node()
    finally:
        context.try_shutdown()
        os.environ.pop("ROS_DOMAIN_ID") if old is None else os.environ.update(ROS_DOMAIN_ID=old)
        system.stop_all()
    path = tmp / "rec" / "gen0002-robot0005.mcap"
    assert path.is_file(), system.log("bridge")  # where the bridge was told to record
    return path, read_recording(path)


def test_bridge_records_each_evaluation_step_with_sim_time_and_metadata(recorded, robot):
    path, messages = recorded
    model, body = robot
    by_topic = {leaf: [m for m in messages if m.topic == f"{NS}/{leaf}"] for leaf in TYPES}
    assert {m.topic for m in messages} == {f"{NS}/{leaf}" for leaf in TYPES}
    steps = len(by_topic["step"])
    assert steps == 300  # Thrower-v0's episode
    for leaf, typ in TYPES.items():
        got = by_topic[leaf]
        assert len(got) == steps and all(type(m.message) is typ for m in got), leaf
        assert [m.log_time_ns for m in got] == [round(t * SIM_DT * 1e9)
                                                for t in range(1, steps + 1)], leaf
    info = [json.loads(m.message.data) for m in by_topic["step"]]
    assert [s["t"] for s in info] == list(range(1, steps + 1))
    assert info[-1]["truncated"] and not any(s["truncated"] for s in info[:-1])
    graph = build_graph(body)
    actions = np.stack([from_matrix(m.message) for m in by_topic["actions"]])
    assert actions.shape == (steps, graph.num_actuators)
    assert actions.min() >= 0.6 and actions.max() <= 1.6
    assert from_matrix(by_topic["node_features"][0].message).shape[0] == graph.num_nodes
    robot_marker = [k for k in by_topic["markers"][0].message.markers if k.ns == "robot"][0]
    assert robot_marker.header.stamp.nanosec == round(SIM_DT * 1e9)  # stamped in sim time

    # the recording is the robot's deterministic episode itself
    envs = LocalEnvs(EnvSpec("Thrower-v0", body.tolist(), 1, model.obs_kind, "centered"))
    obs, ret = envs.reset([META["eval_seed"]]), 0.0
    for t in range(steps):
        with torch.inference_mode():
            u = model.actor(torch.from_numpy(obs)).numpy()
        step = envs.step(u)
        obs, ret = step.obs, ret + float(step.rewards[0])
        if t < 3:
            assert np.allclose(from_matrix(by_topic["points"][t].message),
                               envs.envs[0].point_positions(), atol=1e-5)
    envs.close()
    assert info[-1]["episode_return"] == pytest.approx(ret, rel=1e-9, abs=1e-12)

    meta = recording_metadata(path)
    want = {"task": "Thrower-v0", "method": "gat-local", "robot_id": "5", "parent": "3",
            "body": body_hash(body), "generation": "2",
            "fitness": "0.25", "seed": "17", "run_seed": "1", "eval_seed": "17",
            "action_mode": "centered", "sim_dt_s": repr(SIM_DT)}
    assert {k: meta.get(k) for k in want} == want
    assert meta["evogym_version"] and meta["wall_clock_start_utc"]


def _replay(system, name, *args) -> subprocess.Popen:
    """The replay node's own entry point (`ros2 run codesign_ros replay` runs its main)."""
    log = open(system.tmp / f"{name}.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "codesign_ros.nodes.replay", *map(str, args)],
                            env=system.env, stdout=log, stderr=subprocess.STDOUT)
    system.procs[name] = proc
    return proc


def _listen(node, topics: dict) -> dict:
    got = {topic: [] for topic in topics}
    for topic, typ in topics.items():
        node.create_subscription(typ, topic, lambda m, t=topic: got[t].append(
            (time.monotonic(), m)), SUB_QOS)
    return got


def _spin_until_exit(node, proc, got: dict, expected: int, timeout=60) -> int:
    """Spins until replay exits and ``expected`` messages have come (``timeout``: a hang
    guard)."""
    deadline = time.time() + timeout
    while (proc.poll() is None or sum(map(len, got.values())) < expected) and \
            time.time() < deadline:
        rclpy.spin_once(node, timeout_sec=0.005)
    assert proc.poll() is not None, "replay did not finish"
    return proc.returncode


def test_replay_republishes_a_bridge_recording_in_order(recorded, system, ros_here):
    path, messages = recorded
    got = _listen(ros_here, {f"{NS}/{leaf}": typ for leaf, typ in TYPES.items()})
    # the whole recording fits the topics' history (300 messages a topic): this process decodes
    # MarkerArrays more slowly than replay sends them, and under load it lagged more than the
    # default depth of 50 behind and lost the oldest
    proc = _replay(system, "replay", path, "--rate", "0.5", "--wait-subscribers", "1",
                   "--depth", "1000")
    assert _spin_until_exit(ros_here, proc, got, len(messages)) == 0, system.log("replay")
    for leaf, typ in TYPES.items():
        want = [m.message for m in messages if m.topic == f"{NS}/{leaf}"]
        assert [m for _, m in got[f"{NS}/{leaf}"]] == want, leaf
    log = system.log("replay")
    assert "1800 messages on 6 topics" in log and "1800 messages sent" in log
    # this process decodes more slowly than replay sends (the receiver lags), so the replay's
    # own clock is the timing to check; test_replay_keeps_the_recorded_relative_timing...
    # checks arrival gaps of small messages
    played, planned = map(float, re.search(r"the last in ([\d.]+) s for ([\d.]+) s", log).groups())
    assert planned == pytest.approx(299 * SIM_DT / 0.5, abs=1e-3)
    assert planned <= played < 1.3 * planned
    arrivals = [t for t, _ in got[f"{NS}/step"]]
    assert arrivals[-1] - arrivals[0] > 0.9 * planned


@pytest.fixture
def irregular(tmp_path):
    """A recording of strings at uneven log times (s), and those times."""
    times = [0.0, 0.3, 0.35, 0.9, 1.0, 1.6]
    path = tmp_path / "irregular.mcap"
    with RolloutRecorder(path, {"task": "none"}) as rec:
        for i, t in enumerate(times):
            rec.write("/replay_test/a", String(data=str(i)), sim_time_s=t)
    return path, times


def test_replay_keeps_the_recorded_relative_timing_scaled_by_rate(irregular, system,
                                                                    ros_here):
    path, times = irregular
    topics = _listen(ros_here, {"/replay_test/a": String})
    got = topics["/replay_test/a"]
    proc = _replay(system, "replay", path, "--rate", "2", "--start", "0.32",
                   "--wait-subscribers", "1")
    assert _spin_until_exit(ros_here, proc, topics, len(times) - 2) == 0, system.log("replay")
    assert [m.data for _, m in got] == ["2", "3", "4", "5"]  # --start 0.32 s skips two
    # Arrival times against the plan (recorded offsets from the first sent, halved), taking the
    # least delayed message as on time: on a loaded 2-core machine one message can arrive late
    # (the receiver was not scheduled), but none may arrive early, and lateness never
    # accumulates. Replaying at rate 1, or sending all at once, is off by 0.3 s or more.
    arrived = np.array([t for t, _ in got])
    planned = (np.array(times[2:]) - times[2]) / 2
    delay = arrived - planned
    late = delay - delay.min()
    assert late.max() < 0.15, (arrived - arrived[0], planned)


def test_replay_loops_until_stopped(irregular, system, ros_here):
    path, _ = irregular
    got = _listen(ros_here, {"/replay_test/a": String})["/replay_test/a"]
    proc = _replay(system, "replay", path, "--rate", "8", "--loop", "--wait-subscribers", "1")
    deadline = time.time() + 30
    while len(got) < 14 and time.time() < deadline and proc.poll() is None:
        rclpy.spin_once(ros_here, timeout_sec=0.01)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=20) == 0, system.log("replay")
    assert [m.data for _, m in got][:14] == [str(i % 6) for i in range(14)]


def _cli(*args) -> subprocess.CompletedProcess:
    """`python -m codesign_ros replay ...`"""
    return subprocess.run([sys.executable, "-m", "codesign_ros", "replay", *map(str, args)],
                          capture_output=True, text=True, timeout=60)


def test_corrupt_truncated_and_missing_recordings_exit_2_naming_the_file(recorded, tmp_path,
                                                                         capsys):
    path, messages = recorded
    data = path.read_bytes()
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 4])
    corrupt = tmp_path / "corrupt.mcap"
    with open(path, "rb") as fh:  # the middle of a chunk's compressed messages
        chunk = make_reader(fh).get_summary().chunk_indexes[1]
    middle = chunk.chunk_start_offset + chunk.chunk_length - chunk.compressed_size // 2
    corrupt.write_bytes(data[:middle] + bytes(b ^ 0x5A for b in data[middle:middle + 64])
                        + data[middle + 64:])
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n" * 10)

    res = _cli(truncated)  # one end to end, as a user runs it
    assert res.returncode == 2, res
    assert str(truncated) in res.stderr and "truncated" in res.stderr
    assert "readable part" in res.stderr and "--allow-truncated" in res.stderr

    cases = {corrupt: "corrupt", text: "not an MCAP file", tmp_path / "absent.mcap":
             "cannot open", tmp_path: "cannot read"}
    for bad, why in cases.items():
        assert replay.run(["replay", str(bad)]) == 2
        err = capsys.readouterr().err
        assert str(bad) in err and why in err, err
    # the readable part of the truncated file is a prefix of the recording
    assert replay.run(["replay", str(truncated), "--allow-truncated", "--start", "99"]) == 2
    assert "past the recording's end" in capsys.readouterr().err
    assert replay.run(["replay", str(truncated), "--allow-truncated", "--depth", "0"]) == 2
    assert "--depth must be >= 1, got 0" in capsys.readouterr().err
    part = replay.load(truncated, allow_truncated=True)
    assert 0 < len(part) < len(messages)
    assert [(m.topic, m.log_time_ns) for m in part] == \
        [(m.topic, m.log_time_ns) for m in messages[:len(part)]]


def test_rerun_without_the_viewer_module_exits_2(irregular, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "codesign_ros.nodes.recording_view", None)  # import fails
    assert replay.run(["replay", str(irregular[0]), "--rerun"]) == 2
    err = capsys.readouterr().err
    assert "codesign_ros.nodes.recording_view" in err and "without --rerun" in err


def test_rerun_hands_the_file_to_show_recording(irregular, monkeypatch):
    import types
    calls = []
    view = types.ModuleType("codesign_ros.nodes.recording_view")
    view.show_recording = lambda path, spawn, save: calls.append((path, spawn, save))
    monkeypatch.setitem(sys.modules, "codesign_ros.nodes.recording_view", view)
    assert replay.run(["replay", str(irregular[0]), "--rerun", "--save", "x.rrd"]) == 0
    assert calls == [(str(irregular[0]), False, "x.rrd")]
