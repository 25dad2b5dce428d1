"""Faults in series: 20 SIGKILLs of random nodes while a stranger sends garbage, and the run
ends exactly as the uninterrupted single-process run of its config."""
import json
import random
import re
import signal
import time

import pytest

from codesign_ros.config import load_config

SMOKE = "config/smoke.yaml"
ROBOTS, POPULATION = 14, 3      # a small config that lasts long enough for 20 kills
KILLS, MANAGER_KILLS = 20, 4


class Chaos:
    """The system under test: each role's current process, started again after each kill."""

    def __init__(self, system, out):
        self.system, self.out = system, out
        self.roles = {
            "manager": ("evolution_manager", f"config:={SMOKE}", f"output_dir:={out}",
                        f"robots:={ROBOTS}", f"population_size:={POPULATION}",
                        "lease_timeout_s:=4.0", "rerun:=off"),
            "sim1": ("simulator_bridge", "bridge_name:=sim1", "evaluate_best:=false",
                     "record:=false"),
            **{f"w{i}": ("trainer_worker", f"worker_name:=w{i}", "simulator_bridges:=sim1",
                         "bridge_timeout_s:=5.0", "retry_after_failure_s:=1.0",
                         "weights_timeout_s:=10.0") for i in (1, 2, 3)},
        }
        self.lives = {role: 0 for role in self.roles}
        self.logs: dict[str, list[str]] = {role: [] for role in self.roles}

    def start(self, role):
        exe, *params = self.roles[role]
        name = f"{role}.{self.lives[role]}"
        self.lives[role] += 1
        self.logs[role].append(name)
        return self.system.start(name, exe, *params)

    def current(self, role):
        return self.system.procs[self.logs[role][-1]]

    def log(self, role) -> str:
        return "".join(self.system.log(name) for name in self.logs[role])


def _garbage(node, rng):
    """Publishers of random bytes on every input topic, and a client that takes jobs and never
    answers; returns a function that sends one round."""
    from std_msgs.msg import String, UInt8MultiArray
    from std_srvs.srv import Trigger

    from codesign_ros.nodes.common import (
        BEST_ROBOT,
        GET_JOB,
        JOB_WEIGHTS,
        LATCHED,
        LATEST,
        PROGRESS,
        RELIABLE,
        RESULTS,
        STATUS,
        sim_topic,
    )
    # each topic with its own QoS, so that the garbage reaches every subscriber
    blobs = [node.create_publisher(UInt8MultiArray, t, qos)
             for t, qos in ((RESULTS, RELIABLE), (JOB_WEIGHTS, LATCHED), (BEST_ROBOT, LATEST),
                            (sim_topic("sim1", "requests"), RELIABLE),
                            (sim_topic("sim1", "evaluate"), RELIABLE))]
    texts = [node.create_publisher(String, t, qos)
             for t, qos in ((PROGRESS, RELIABLE), (STATUS, LATCHED))]
    taker = node.create_client(Trigger, GET_JOB)

    def send():
        for pub in blobs:
            msg = UInt8MultiArray()
            msg.data = rng.randbytes(rng.randrange(0, 2000))
            pub.publish(msg)
        for pub in texts:
            pub.publish(String(data=rng.choice([
                rng.randbytes(50).hex(), "{}", json.dumps({"run_id": rng.randbytes(4).hex()}),
                json.dumps({"schema": "codesign_ros/heartbeat/2", "worker": "mallory",
                            "job_id": "0-1", "state": "training", "run_id": "0" * 32,
                            "lease_token": "0" * 16 + "." + "0" * 32})])))
        if taker.service_is_ready() and rng.random() < 0.3:
            taker.call_async(Trigger.Request())  # a lease that nobody will ever claim

    return send


@pytest.mark.slow
def test_twenty_kills_and_a_stranger_change_nothing(system, ros_here, tmp_path):
    import rclpy

    from codesign_ros.evolution import run_codesign
    cfg = load_config(SMOKE, robots=ROBOTS, population_size=POPULATION)
    reference = tmp_path / "reference"
    run_codesign(cfg, reference)
    out = tmp_path / "run"
    chaos = Chaos(system, out)
    for role in chaos.roles:
        chaos.start(role)
    rng = random.Random(2026)
    schedule = ["manager"] * MANAGER_KILLS + ["sim1"] * 3
    schedule += [rng.choice(["w1", "w2", "w3"]) for _ in range(KILLS - len(schedule))]
    rng.shuffle(schedule)
    garbage = _garbage(ros_here, rng)
    chaos.system.wait_log(chaos.logs["manager"][-1], "waiting for trainer workers")

    def wait(seconds):  # spinning the stranger, which sends a round of garbage every 0.25 s
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            garbage()
            rclpy.spin_once(ros_here, timeout_sec=0.25)

    kills = {}
    for victim in schedule:
        wait(rng.uniform(1.0, 4.0))
        proc = chaos.current(victim)
        assert proc.poll() is None, f"{victim} died by itself:\n{chaos.log(victim)[-3000:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills[victim] = kills.get(victim, 0) + 1
        wait(rng.uniform(0.2, 2.0))
        chaos.start(victim)
    manager = chaos.current("manager")
    deadline = time.monotonic() + 400
    while manager.poll() is None:
        assert time.monotonic() < deadline, chaos.log("manager")[-5000:]
        wait(0.5)
    assert manager.wait() == 0, chaos.log("manager")[-5000:]

    # the result is the uninterrupted single-process run's, byte for byte
    assert (out / "generations.jsonl").read_text() == \
        (reference / "generations.jsonl").read_text()
    # every robot trained and counted once: one result file each, no robot accepted twice
    assert sorted(int(p.stem) for p in (out / "robots").glob("*.json")) == list(range(ROBOTS))
    log = chaos.log("manager")
    accepted = re.findall(r"robot (\d+) trained by", log)
    assert len(accepted) == len(set(accepted)), accepted
    for role in chaos.roles:
        assert "Traceback" not in chaos.log(role), chaos.log(role)
    # the stranger's garbage was seen, and dropped, by every kind of node (the manager's
    # counts are the last manager's, which ran under garbage too)
    dropped = json.loads((out / "status.json").read_text())["dropped"]
    assert dropped.get("malformed result", 0) > 0 and dropped.get("malformed heartbeat", 0) > 0
    assert "dropped job weights" in chaos.log("w1") + chaos.log("w2") + chaos.log("w3")
    assert "dropped" in chaos.log("sim1")
    expired = log.count("expired (")
    released = len(re.findall(r"\(attempt [2-9]\d*\)", log))
    print(f"\nchaos: kills {dict(sorted(kills.items()))}, {sum(kills.values())} in all; "
          f"leases expired {expired}; jobs re-leased {released}; manager lives "
          f"{chaos.lives['manager']}")
    assert sum(kills.values()) == KILLS and kills["manager"] == MANAGER_KILLS
    left = system.stop_all(timeout=20)
    assert all(p.poll() is not None for p in system.procs.values()), left
