"""The simulator bridge for real: EvoGym in its own process, driven over Fast DDS."""
import json
import time
from dataclasses import replace

import numpy as np
import pytest
import rclpy
from safetensors.numpy import save as st_save
from std_msgs.msg import Float32MultiArray, String, UInt8MultiArray
from visualization_msgs.msg import MarkerArray

from codesign_ros.graph import build_graph
from codesign_ros.morphology import random_body
from codesign_ros.nodes.sim_client import BridgeClient, BridgeError, RemoteEnvs
from codesign_ros.nodes.views import from_matrix
from codesign_ros.policies import PolicyConfig, make_actor_critic
from codesign_ros.ppo import PPOConfig, train_ppo
from codesign_ros.simulation import EnvSpec, LocalEnvs
from codesign_ros.wire import encode_tensors

TINY = PPOConfig(num_steps=32, num_envs=2, num_updates=2, eval_interval=1, num_minibatches=2,
                 update_epochs=1)


@pytest.fixture
def bridge(system):
    system.start("bridge", "simulator_bridge", "bridge_name:=sim1", "publish_period_s:=0.05",
                 "record:=false")
    system.wait_log("bridge", "ready on /codesign/sim/sim1/requests", timeout=60)
    return system


def _client(**kw):
    return BridgeClient("test_sim_client", ["sim1"], **kw)


@pytest.mark.parametrize("method, policy", [("mlp", {}), ("gat-local", {}),
                                            ("gat-local", {"actor_head": "shared",
                                                           "node_norm": "node",
                                                           "pooling": "moments"})])
def test_training_through_the_bridge_equals_training_in_process(bridge, ros_here, method,
                                                                 policy):
    body = random_body((4, 4), np.random.default_rng(4))
    client = _client()
    try:
        results = []
        for make_envs in (LocalEnvs, lambda spec: RemoteEnvs(client, spec, robot_id=1)):
            model = make_actor_critic(method, body, "Thrower-v0", PolicyConfig(**policy),
                                      seed=3)
            res = train_ppo(model, "Thrower-v0", replace(TINY, episode_steps=40), seed=11,
                            make_envs=make_envs)
            results.append((res.fitness, res.curve, res.sim_steps,
                            [p.detach().clone() for p in model.parameters()]))
    finally:
        client.destroy()
    (f1, c1, s1, p1), (f2, c2, s2, p2) = results
    assert (f1, c1, s1) == (f2, c2, s2)
    assert all(bool((a == b).all()) for a, b in zip(p1, p2))


def test_bridge_publishes_graph_observations_and_geometry(bridge, ros_here):
    node = ros_here
    got: dict[str, list] = {"nodes": [], "edges": [], "points": [], "markers": [], "step": []}
    for leaf, typ in (("node_features", Float32MultiArray), ("edges", Float32MultiArray),
                      ("points", Float32MultiArray), ("markers", MarkerArray), ("step", String)):
        key = {"node_features": "nodes"}.get(leaf, leaf)
        node.create_subscription(typ, f"/codesign/sim/sim1/{leaf}",
                                 lambda m, k=key: got[k].append(m), 10)
    body = random_body((5, 5), np.random.default_rng(9))
    graph = build_graph(body)
    client = _client()
    try:
        envs = RemoteEnvs(client, EnvSpec("Thrower-v0", body.tolist(), 1, "flat", reset_seed=1))
        envs.reset()
        deadline = time.time() + 30
        while time.time() < deadline and min(len(v) for v in got.values()) < 2:
            envs.step(np.zeros((1, graph.num_actuators), np.float32))
            rclpy.spin_once(node, timeout_sec=0.0)
        envs.close()
    finally:
        client.destroy()
    assert min(len(v) for v in got.values()) >= 2, {k: len(v) for k, v in got.items()}
    feats = from_matrix(got["nodes"][-1])
    assert feats.shape[0] == graph.num_nodes
    assert [d.label for d in got["nodes"][-1].layout.dim] == ["node", "feature"]
    edges = from_matrix(got["edges"][-1])
    assert edges.shape == (graph.num_edges, 4)
    assert np.array_equal(edges[:, :2].T.astype(int), graph.edge_index)
    points = from_matrix(got["points"][-1])
    assert points.shape == (graph.num_nodes, 2)
    robot = [m for m in got["markers"][-1].markers if m.ns == "robot"][0]
    assert len(robot.points) == 6 * len(graph.voxel_cells)  # two triangles per voxel
    xs = [p.x for p in robot.points]
    assert min(xs) == pytest.approx(points[:, 0].min(), abs=1e-5)
    assert {m.ns for m in got["markers"][-1].markers} >= {"robot", "ground", "package"}


def test_bridge_survives_bad_requests(bridge, ros_here):
    node = ros_here
    pub = node.create_publisher(UInt8MultiArray, "/codesign/sim/sim1/requests", 10)
    deadline = time.time() + 20
    while pub.get_subscription_count() == 0 and time.time() < deadline:
        time.sleep(0.05)
    bad = [b"", b"\x00" * 7, b"garbage that is not safetensors",
           encode_tensors("sim_request", {"schema": "codesign_ros/sim_request/1", "op": "step",
                                          "session": "nope", "seq": 1},
                          {"actions": np.zeros((1, 3), np.float32)})]
    bad.append(st_save({}, metadata={"json": json.dumps(
        {"schema": "codesign_ros/sim_request/1", "op": "fly", "session": "x", "seq": 1})}))
    bad.append(st_save({}, metadata={"json": "{not json"}))
    for blob in bad:
        msg = UInt8MultiArray()
        msg.data = blob
        pub.publish(msg)
    # the bridge reports each bad request as it takes it (the messages of one writer, in order)
    for said in ("too short for a safetensors header", "no open session 'nope'",
                 "schema violation at op", "not JSON"):
        bridge.wait_log("bridge", said, timeout=60)
    client = _client(timeout_s=10)
    body = random_body((4, 4), np.random.default_rng(2))
    try:
        with pytest.raises(BridgeError, match="unknown task|EvoGym tasks"):
            RemoteEnvs(client, EnvSpec("NoSuchTask-v9", body.tolist(), 1))
        envs = RemoteEnvs(client, EnvSpec("Thrower-v0", body.tolist(), 2, reset_seed=3))
        with pytest.raises(BridgeError, match="step before reset"):
            envs.step(np.zeros((2, build_graph(body).num_actuators), np.float32))
        envs.reset()
        with pytest.raises(BridgeError, match="actions of shape"):
            envs.step(np.zeros((2, 99), np.float32))
        step = envs.step(np.zeros((2, build_graph(body).num_actuators), np.float32))
        assert step.obs.shape[0] == 2
        envs.close()
    finally:
        client.destroy()
    log = bridge.log("bridge")
    assert "too short for a safetensors header" in log
    assert "schema violation at op" in log and "not JSON" in log
    assert "no open session 'nope'" in log
    assert bridge.procs["bridge"].poll() is None


def test_worker_reports_a_missing_bridge_and_gives_the_job_back(system, tmp_path):
    out = tmp_path / "run"
    system.start("manager", "evolution_manager", "config:=config/smoke.yaml",
                 f"output_dir:={out}", "robots:=3", "population_size:=3")
    system.start("worker", "trainer_worker", "worker_name:=w1", "simulator_bridges:=absent",
                 "bridge_timeout_s:=3.0")
    system.wait_log("worker", "no simulator bridge 'absent'", timeout=90)
    system.wait_log("manager", "gave job", timeout=30)
    # the bridge comes up late: the same worker then trains every robot through it
    system.start("bridge", "simulator_bridge", "bridge_name:=absent", "record:=false")
    assert system.procs["manager"].wait(timeout=300) == 0, system.log("manager")
    assert json.loads((out / "summary.json").read_text())["robots_trained"] == 3


def test_system_with_bridges_reproduces_the_single_process_run(system, smoke_reference,
                                                               tmp_path):
    """manager + 2 workers, each simulating in its own bridge: the same science as one process;
    the bridges also play the best robot of every generation."""
    import json
    single = smoke_reference
    out = tmp_path / "distributed"
    for b in ("sim1", "sim2"):
        system.start(b, "simulator_bridge", f"bridge_name:={b}", "evaluate_best:=" +
                     ("true" if b == "sim1" else "false"))
    manager = system.start("manager", "evolution_manager", "config:=config/smoke.yaml",
                           f"output_dir:={out}")
    # w1 named as `ros2 launch` names a worker: every node of its process would take the name
    system.start("w1", "trainer_worker", "worker_name:=w1", "simulator_bridges:=sim1",
                 remaps=("__node:=trainer_worker_1",))
    system.start("w2", "trainer_worker", "worker_name:=w2", "simulator_bridges:=sim2")
    assert manager.wait(timeout=300) == 0, system.log("manager")
    assert "Publisher already registered" not in system.log("w1")
    assert (single / "generations.jsonl").read_text() == (out / "generations.jsonl").read_text()
    generations = len((out / "generations.jsonl").read_text().splitlines())
    # the bridge plays the generations' best robots in order; the last one's recording ends it
    best = json.loads((out / "generations.jsonl").read_text().splitlines()[-1])["best_robot"]
    system.wait_log("sim1", f"gen{generations - 1:04d}-robot{best:04d}.mcap", timeout=120)
    assert "session" in system.log("sim2") and "evaluated robot" not in system.log("sim2")
    assert generations >= 2
    # one recording per generation's best robot, in the run folder (the bridge can reach it)
    assert len(list((out / "recordings").glob("gen*-robot*.mcap"))) == generations


def test_recordings_go_only_to_the_served_runs_folder(tmp_path, monkeypatch):
    import json
    from pathlib import Path

    from codesign_ros.nodes.bridge_recordings import EvaluationRecordings
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text(json.dumps({"run_id": "a" * 32}))
    victim = tmp_path / "victim"  # looks like a run folder to the old check: config.json only
    victim.mkdir()
    (victim / "config.json").write_text("{}")
    logged = []
    rec = EvaluationRecordings("b", None, {}, lambda level, text: logged.append((level, text)))
    ok = {"run_dir": str(run), "run_id": "a" * 32, "robot_id": 1}
    assert rec.folder(ok, "a" * 32) == run / "recordings"
    for meta, served in [(ok, None), (ok, "b" * 32), ({**ok, "run_id": "b" * 32}, "a" * 32),
                         ({**ok, "run_dir": str(victim)}, "a" * 32)]:
        assert rec.folder(meta, served) == Path("recordings")
    assert len(logged) == 4 and all(level == "warning" and "not recording robot 1" in text
                                    for level, text in logged)
    assert EvaluationRecordings("b", tmp_path / "mine", {}, print).folder(
        {**ok, "run_dir": str(victim)}) == tmp_path / "mine"


def test_the_evaluation_queue_is_bounded_and_says_what_it_drops():
    from codesign_ros.nodes.bridge_evaluations import EvaluationPlayer
    logged = []
    player = EvaluationPlayer("b", -1, None, None, print,
                              lambda level, text: logged.append((level, text)), max_waiting=3)
    player.current = object()  # something is playing: robots wait
    for i in range(10):
        player.add(b"", {"robot_id": i, "generation": 0})
    assert [meta["robot_id"] for _, meta in player.waiting] == [7, 8, 9]
    assert len(logged) == 7 and logged[0] == (
        "warning", "evaluation queue full (3 waiting): dropped robot 0 of generation 0")
