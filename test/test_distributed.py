"""The ROS 2 system for real: manager and trainer workers as separate processes on Fast DDS."""
import json
import signal
import time

import numpy as np
import pytest
from conftest import Claims

from codesign_ros.config import load_config

SMOKE = "config/smoke.yaml"


def test_two_workers_reproduce_the_single_process_run(system, smoke_reference, tmp_path):
    single = smoke_reference
    out = tmp_path / "distributed"
    # rerun:=off as the README writes it (ROS reads it as the boolean false)
    manager = system.start("manager", "evolution_manager", f"config:={SMOKE}",
                           f"output_dir:={out}", "rerun:=off")
    system.start("w1", "trainer_worker", "worker_name:=w1")
    system.start("w2", "trainer_worker", "worker_name:=w2")
    assert manager.wait(timeout=300) == 0, system.log("manager")
    assert (single / "generations.jsonl").read_text() == (out / "generations.jsonl").read_text()
    assert not (out / "run.rrd").exists()  # rerun was off
    # the nodes' run ends with the single-process run's summary
    assert json.loads((out / "summary.json").read_text()) == \
        json.loads((single / "summary.json").read_text())
    workers = {json.loads(p.read_text())["worker"] for p in (out / "robots").glob("*.json")}
    assert workers == {"w1", "w2"}
    # the manager's status counts what its callbacks cost, by kind (bench_manager_load.py)
    status = json.loads((out / "status.json").read_text())
    costs, budget = status["costs_us"], load_config(SMOKE).budget
    assert costs["result"]["n"] == budget and costs["get_job"]["n"] >= budget, costs
    assert costs["generation"]["n"] == len((out / "generations.jsonl").read_text().splitlines())
    assert costs["heartbeat"]["n"] >= budget and costs["timer"]["n"] >= 1, costs
    assert all(c["mean"] > 0 and c["wall_mean"] > 0 for c in costs.values()), costs
    assert status["cpu_s"] > 0
    for name in ("w1", "w2"):
        proc = system.procs[name]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert "Traceback" not in system.log(name)


def test_a_killed_worker_loses_no_robot(system, ros_here, tmp_path):
    out = tmp_path / "run"
    claims = Claims(ros_here, ["doomed"])
    manager = system.start("manager", "evolution_manager", f"config:={SMOKE}",
                           f"output_dir:={out}", "lease_timeout_s:=3.0")
    doomed = system.start("doomed", "trainer_worker", "worker_name:=doomed")
    claims.next()  # killed as it claims its first job: before it has trained anything
    doomed.send_signal(signal.SIGKILL)
    doomed.wait()
    system.start("rescuer", "trainer_worker", "worker_name:=rescuer")
    assert manager.wait(timeout=300) == 0, system.log("manager")
    assert json.loads((out / "status.json").read_text())["leases"]["expired"] >= 1
    lines = [json.loads(x) for x in (out / "generations.jsonl").read_text().splitlines()]
    ids = sorted({r["id"] for line in lines for r in line["robots"]})
    cfg = load_config(SMOKE)
    assert ids == list(range(cfg.budget))
    trained = [int(p.stem) for p in (out / "robots").glob("*.json")]
    assert sorted(trained) == ids  # every robot trained, and recorded exactly once


def test_a_worker_stopped_mid_job_gives_its_lease_back(system, tmp_path):
    out = tmp_path / "run"
    manager = system.start("manager", "evolution_manager", f"config:={SMOKE}",
                           f"output_dir:={out}", "lease_timeout_s:=600.0",
                           "claim_timeout_s:=600.0")
    quitter = system.start("quitter", "trainer_worker", "worker_name:=quitter")
    system.wait_log("quitter", "training robot")
    quitter.send_signal(signal.SIGTERM)
    assert quitter.wait(timeout=20) == 0
    assert "Traceback" not in system.log("quitter")
    system.wait_log("manager", "quitter gave job")
    system.start("finisher", "trainer_worker", "worker_name:=finisher")
    # with a 600 s lease (and claim hold: a loaded machine's slow claim expires nothing),
    # finishing in time proves the job was released, not expired
    assert manager.wait(timeout=300) == 0, system.log("manager")
    leases = json.loads((out / "status.json").read_text())["leases"]
    assert leases["released"] >= 1 and leases["expired"] == 0


def test_malformed_messages_are_dropped_and_the_run_completes(system, tmp_path):
    import rclpy
    from hypothesis import given, settings
    from hypothesis import strategies as st
    from std_msgs.msg import String, UInt8MultiArray

    from codesign_ros import weights
    from codesign_ros.leases import LeaseKey
    from codesign_ros.morphology import random_body
    from codesign_ros.nodes.common import PROGRESS, RELIABLE, RESULTS
    from codesign_ros.policies import make_actor_critic

    out = tmp_path / "run"
    manager = system.start("manager", "evolution_manager", f"config:={SMOKE}",
                           f"output_dir:={out}", "max_blob_bytes:=400000")
    system.wait_log("manager", "waiting for trainer workers")
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=int(system.env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("fuzzer", context=ctx)
        pub_res = node.create_publisher(UInt8MultiArray, RESULTS, RELIABLE)
        pub_prog = node.create_publisher(String, PROGRESS, RELIABLE)
        deadline = time.time() + 30
        while (pub_res.get_subscription_count() == 0 or pub_prog.get_subscription_count() == 0):
            assert time.time() < deadline, "manager never subscribed"
            time.sleep(0.05)

        def send_blob(data: bytes):
            msg = UInt8MultiArray()
            msg.data = data
            pub_res.publish(msg)

        @settings(max_examples=60, deadline=None, database=None)
        @given(st.binary(max_size=3000), st.one_of(
            st.text(max_size=200),
            st.dictionaries(st.text(max_size=10), st.integers() | st.text(max_size=10)).map(
                json.dumps),
            st.fixed_dictionaries({"schema": st.just("codesign_ros/heartbeat/2"),
                                   "worker": st.text(max_size=5), "job_id": st.text(max_size=5),
                                   "state": st.text(max_size=8)}).map(json.dumps)))
        def fuzz(blob, text):
            send_blob(blob)
            pub_prog.publish(String(data=text))

        fuzz()
        # crafted: real weights without result metadata; a well-formed result for a job that
        # does not exist (with a token of this run's, as only its manager can mint: the key is
        # in the run folder); the same with one data byte flipped; a blob over the size limit;
        # results for a real job from another run and from a node that never held its lease
        model = make_actor_critic("mlp", random_body((4, 4), np.random.default_rng(0)),
                                  "Thrower-v0", seed=0)
        send_blob(weights.to_bytes(model, {}))
        key = LeaseKey.for_run(out)
        meta = {"schema": "codesign_ros/result_meta/2", "job_id": "no-such-job",
                "robot_id": 3, "method": "mlp", "fitness": "1.0", "initial_return": "0.0",
                "curve": "[]", "env_steps": 0, "sim_steps": 0, "wall_time": "0", "worker": "x",
                "run_id": key.run_id, "lease_token": key.mint("no-such-job")}
        stranger = LeaseKey.random()
        send_blob(weights.to_bytes(model, {**meta, "job_id": "0-0", "robot_id": 0,
                                           "run_id": stranger.run_id,
                                           "lease_token": stranger.mint("0-0")}))
        send_blob(weights.to_bytes(model, {**meta, "job_id": "0-0", "robot_id": 0,
                                           "lease_token": stranger.mint("0-0")}))
        forged = bytearray(weights.to_bytes(model, meta))
        send_blob(bytes(forged))
        forged[-1] ^= 0xFF
        send_blob(bytes(forged))
        send_blob(bytes(500_000))
        # the manager takes one writer's messages in order: the last one's answer means it
        # has handled every result sent
        system.wait_log("manager", "exceeds the limit", timeout=60)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert manager.poll() is None, "the manager died on bad input:\n" + system.log("manager")
    system.start("worker", "trainer_worker")
    assert manager.wait(timeout=300) == 0, system.log("manager")
    log = system.log("manager")
    for expected in ("dropped a result", "dropped a progress message", "sha256 mismatch",
                     "exceeds the limit", "schema violation", "result_meta",
                     "ignored a unknown result for job no-such-job",
                     "dropped a result for job 0-0 from x: it belongs to another run",
                     "dropped a result for job 0-0 from x: its sender never held a lease"):
        assert expected in log, expected
    assert "Traceback" not in log
    lines = (out / "generations.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["robots_trained"] == load_config(SMOKE).budget


def test_a_bad_parameter_stops_the_manager_with_a_clear_error(system, tmp_path):
    manager = system.start("manager", "evolution_manager", "task:=Nowhere-v0",
                           f"output_dir:={tmp_path / 'run'}")
    assert manager.wait(timeout=60) == 2
    log = system.log("manager")
    assert "unknown task 'Nowhere-v0'" in log and "Traceback" not in log
    manager = system.start("manager2", "evolution_manager", "lease_timeout_s:=soon",
                           f"output_dir:={tmp_path / 'run'}")
    assert manager.wait(timeout=60) == 2
    log = system.log("manager2")
    assert "parameter lease_timeout_s must be a number, got 'soon'" in log
    assert "Traceback" not in log
    manager = system.start("manager3", "evolution_manager", "claim_timeout_s:=0.0",
                           f"output_dir:={tmp_path / 'run3'}")
    assert manager.wait(timeout=60) == 2
    log = system.log("manager3")
    assert "parameter claim_timeout_s must be > 0, got 0.0" in log and "Traceback" not in log
    assert not (tmp_path / "run3").exists()  # refused before the run folder is made


def test_a_killed_manager_resumes_to_the_same_result(system, smoke_reference, tmp_path):
    single = smoke_reference
    out = tmp_path / "run"
    params = (f"config:={SMOKE}", f"output_dir:={out}", "lease_timeout_s:=5.0")
    first = system.start("manager1", "evolution_manager", *params)
    system.start("worker", "trainer_worker", "worker_name:=steady")
    system.wait_log("manager1", "generation 0:")
    first.send_signal(signal.SIGKILL)
    first.wait()
    second = system.start("manager2", "evolution_manager", *params)
    assert second.wait(timeout=300) == 0, system.log("manager2")
    assert json.loads((out / "status.json").read_text())["resumed"]
    assert (single / "generations.jsonl").read_text() == (out / "generations.jsonl").read_text()


def test_a_manager_without_workers_says_so_and_a_late_worker_finishes_the_run(
        system, ros_here, tmp_path):
    import rclpy
    from std_msgs.msg import String

    from codesign_ros.nodes.common import BEST, LATCHED, LATEST, NEWBORNS, POPULATION, STATUS
    from codesign_ros.wire import decode_json
    manager = system.start("manager", "evolution_manager", f"config:={SMOKE}",
                           f"output_dir:={tmp_path / 'run'}", "robots:=5", "population_size:=3")
    states, seen = [], {"newborn": [], "population": [], "best": []}
    ros_here.create_subscription(String, STATUS, lambda m: states.append(json.loads(m.data)),
                                 LATCHED)
    for topic, schema, qos in ((NEWBORNS, "newborn", LATCHED), (POPULATION, "population", LATEST),
                               (BEST, "best", LATEST)):
        ros_here.create_subscription(
            String, topic, lambda m, k=schema: seen[k].append(decode_json(k, m.data)), qos)
    deadline = time.time() + 60
    while not any(s["state"] == "waiting for workers" for s in states):
        assert time.time() < deadline, states
        rclpy.spin_once(ros_here, timeout_sec=0.1)
    assert states[-1]["waiting_for_workers"] and states[-1]["queued"]
    system.start("worker", "trainer_worker", "worker_name:=late")
    while manager.poll() is None:
        rclpy.spin_once(ros_here, timeout_sec=0.1)
    assert manager.wait(timeout=300) == 0, system.log("manager")
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["robots_trained"] == 5
    best = json.loads((tmp_path / "run" / "best.json").read_text())
    deadline = time.time() + 30  # a hang guard: what the manager sent before it exited
    while not (len(seen["newborn"]) >= 5 and seen["population"][-1:] and
               seen["population"][-1]["finished"] and seen["best"][-1:] and
               seen["best"][-1]["robot_id"] == best["id"]):
        assert time.time() < deadline, {k: v[-1:] for k, v in seen.items()}
        rclpy.spin_once(ros_here, timeout_sec=0.05)
    # a user echoing the topics sees each newborn once, the population and the best robot
    assert sorted(n["robot_id"] for n in seen["newborn"]) == [0, 1, 2, 3, 4]
    assert all(n["inherits"] == (n["parent"] is not None) for n in seen["newborn"])
    final = seen["population"][-1]
    assert final["finished"] and all(r["fitness"] is not None for r in final["robots"])


@pytest.mark.slow
def test_runs_on_one_domain_keep_to_themselves(system, ros_here, smoke_reference, tmp_path):
    # one domain, two namespaces: in /a, runs A (seed 0) and B (seed 1: another config) share
    # two workers; in /b, runs C and D (both seed 0: the same config, two folders) share two
    # others. A stranger replays every result it hears in each. Each run ends with its own
    # single-process result.
    import rclpy
    from std_msgs.msg import String, UInt8MultiArray

    from codesign_ros.evolution import run_codesign
    from codesign_ros.nodes.common import LATCHED, RELIABLE, RESULTS, STATUS

    ref_b = tmp_path / "reference-seed1"
    run_codesign(load_config(SMOKE, seed=1), ref_b)
    runs = {"A": (0, "a"), "B": (1, "a"), "C": (0, "b"), "D": (0, "b")}
    for name, (seed, ns) in runs.items():
        system.start(f"manager{name}", "evolution_manager", f"config:={SMOKE}", f"seed:={seed}",
                     f"output_dir:={tmp_path / name}", "lease_timeout_s:=5.0", "rerun:=off",
                     remaps=(f"__ns:=/{ns}",))
    for ns in "ab":
        for i in (1, 2):
            system.start(f"w{ns}{i}", "trainer_worker", f"worker_name:=w{ns}{i}",
                         remaps=(f"__ns:=/{ns}",))
    heard, status = set(), {}  # results heard; run id -> the manager's latest status
    for ns in "ab":
        replay = ros_here.create_publisher(UInt8MultiArray, f"/{ns}/{RESULTS}", RELIABLE)

        def again(msg, replay=replay):  # the probe hears its own replays: each goes out once
            data = bytes(msg.data)
            if data not in heard:
                heard.add(data)
                replay.publish(msg)

        ros_here.create_subscription(UInt8MultiArray, f"/{ns}/{RESULTS}", again, RELIABLE)
        ros_here.create_subscription(
            String, f"/{ns}/{STATUS}", lambda m: status.__setitem__(json.loads(m.data)["run_id"],
                                                                    json.loads(m.data)), LATCHED)
    managers = [system.procs[f"manager{n}"] for n in runs]
    deadline = time.time() + 400  # a hang guard
    # until every manager has exited and its last status (the run finished) has been heard
    while any(m.poll() is None for m in managers) or \
            sum(s["finished"] for s in status.values()) < len(runs):
        assert time.time() < deadline, "\n".join(system.log(f"manager{n}")[-2000:] for n in runs)
        rclpy.spin_once(ros_here, timeout_sec=0.1)
    for name in runs:
        assert system.procs[f"manager{name}"].wait() == 0, system.log(f"manager{name}")
    want = {"A": smoke_reference, "B": ref_b, "C": smoke_reference, "D": smoke_reference}
    budget = load_config(SMOKE).budget
    for name, ref in want.items():
        assert (tmp_path / name / "generations.jsonl").read_text() == \
            (ref / "generations.jsonl").read_text(), name
        trained = sorted(int(p.stem) for p in (tmp_path / name / "robots").glob("*.json"))
        assert trained == list(range(budget)), name
    workers = {n: {json.loads(p.read_text())["worker"]
                   for p in (tmp_path / n / "robots").glob("*.json")} for n in runs}
    assert workers["A"] | workers["B"] <= {"wa1", "wa2"}  # the namespaces do not mix
    assert workers["C"] | workers["D"] <= {"wb1", "wb2"}
    assert len(heard) >= 4 * budget
    # what each manager dropped, from its final status: the other run's results and
    # heartbeats in its namespace, and the replays of its own results as duplicates
    ids = {n: json.loads((tmp_path / n / "run.json").read_text())["run_id"] for n in runs}
    assert len(set(ids.values())) == 4
    final = {n: status[ids[n]] for n in runs}
    assert all(final[n]["finished"] for n in runs), final
    for n in runs:
        assert final[n]["dropped"].get("result of another run", 0) > 0, final[n]
        assert final[n]["dropped"].get("heartbeat of another run", 0) > 0, final[n]
    assert sum(final[n]["dropped"].get("duplicate result", 0) for n in runs) > 0, final


def test_a_full_disk_stops_the_manager_in_one_line_and_it_resumes(system, smoke_reference,
                                                                  tmp_path):
    import subprocess
    disk = tmp_path / "disk"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(disk)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        out = disk / "run"
        params = (f"config:={SMOKE}", f"output_dir:={out}", "rerun:=off")
        first = system.start("manager1", "evolution_manager", *params)
        system.start("worker", "trainer_worker", "worker_name:=steady")
        system.wait_log("manager1", "generation 0:")
        filler = disk / "filler"
        with open(filler, "wb") as fh:  # fill what is left of the disk
            try:
                while True:
                    fh.write(bytes(1 << 16))
                    fh.flush()
            except OSError:
                pass
        assert first.wait(timeout=120) == 1, system.log("manager1")
        log = system.log("manager1")
        assert "Traceback" not in log
        errors = [line for line in log.splitlines() if "cannot write the run folder" in line]
        assert len(errors) == 1 and "No space left on device" in errors[0], log
        # the folder still holds a consistent state
        json.loads((out / "checkpoint.json").read_text())
        for line in (out / "generations.jsonl").read_text().splitlines():
            json.loads(line)
        filler.unlink()
        second = system.start("manager2", "evolution_manager", *params)
        assert second.wait(timeout=300) == 0, system.log("manager2")
        assert json.loads((out / "status.json").read_text())["resumed"]
        assert (out / "generations.jsonl").read_text() == \
            (smoke_reference / "generations.jsonl").read_text()
    finally:
        system.stop_all(timeout=20)
        subprocess.run(["umount", "-l", str(disk)], check=False)


def test_an_unwritable_run_folder_is_one_line_at_start(system, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    manager = system.start("manager", "evolution_manager", f"config:={SMOKE}",
                           f"output_dir:={blocker / 'run'}", "rerun:=off")
    assert manager.wait(timeout=60) == 2
    log = system.log("manager")
    assert "Traceback" not in log and "Not a directory" in log, log


def test_a_worker_keeps_apart_siblings_that_inherit_the_same_tensors(ros_here):
    # two children of one parent whose bodies differ only in passive voxels inherit the same
    # tensors; their blobs differ in the header (the job, the body) alone, and each job must
    # start from its own
    from std_msgs.msg import UInt8MultiArray

    from codesign_ros import weights
    from codesign_ros.morphology import random_body
    from codesign_ros.nodes.trainer_worker import TrainerWorker
    from codesign_ros.policies import PolicyConfig, make_actor_critic

    model = make_actor_critic("gat-local", random_body((5, 5), np.random.default_rng(0)),
                              "Walker-v0", PolicyConfig(), seed=0)
    blobs = {job: weights.to_bytes(model, {"job_id": job, "robot_id": str(k), "parent": "0"})
             for k, job in enumerate(("g1-a", "g1-b"))}
    (digest,) = {weights.data_sha256(b) for b in blobs.values()}
    assert blobs["g1-a"] != blobs["g1-b"]
    worker = TrainerWorker()
    try:
        for blob in blobs.values():
            msg = UInt8MultiArray()
            msg.data = blob
            worker.on_weights(msg)
        for job, blob in blobs.items():
            assert worker.inherited({"init_sha256": digest, "job_id": job}) == blob
    finally:
        worker.destroy_node()
