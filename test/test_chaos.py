"""Faults in series: 20 SIGKILLs of random nodes while a stranger sends garbage, and the run
ends exactly as the uninterrupted single-process run of its config.

The kills follow the run, not the clock: each one waits for the next lease a trainer worker
claims (its first heartbeat under a new lease token, on /codesign/progress) and then kills the
schedule's victim: the manager, the simulator bridge every worker trains through, or the worker
that claimed the lease. After its first generation the run has one job in flight (population 3,
2 survivors: one newborn a generation), so at most one robot is accepted between two kills,
besides the first generation's other POPULATION - 1 robots. ROBOTS = KILLS + POPULATION
therefore leaves robots to train after the last kill, however fast the machine.
"""
import json
import random
import re
import signal
import time

import pytest
from conftest import Claims

from codesign_ros.config import load_config

SMOKE = "config/smoke.yaml"
KILLS, MANAGER_KILLS, BRIDGE_KILLS = 20, 4, 3
POPULATION = 3            # with min_survivors 2: one job at a time after generation 0
ROBOTS = KILLS + POPULATION
WORKERS = ("w1", "w2", "w3")
TRIGGER_TIMEOUT_S = 180   # a hang guard only: every claim comes within a lease's expiry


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
            **{w: ("trainer_worker", f"worker_name:={w}", "simulator_bridges:=sim1",
                   "bridge_timeout_s:=5.0", "retry_after_failure_s:=1.0",
                   "weights_timeout_s:=10.0") for w in WORKERS},
        }
        self.lives: dict[str, list[tuple[str, float]]] = {role: [] for role in self.roles}

    def start(self, role):
        exe, *params = self.roles[role]
        name = f"{role}.{len(self.lives[role])}"
        self.lives[role].append((name, time.monotonic()))
        return self.system.start(name, exe, *params)

    def current(self, role):
        return self.system.procs[self.lives[role][-1][0]]

    def started(self, role) -> float:
        return self.lives[role][-1][1]

    def killed(self, role) -> int:
        """Lives of ``role`` that ended by SIGKILL, read from their exit statuses."""
        return sum(self.system.procs[name].poll() == -signal.SIGKILL
                   for name, _ in self.lives[role])

    def log(self, role) -> str:
        return "".join(self.system.log(name) for name, _ in self.lives[role])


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


def _shared_memory_maps(pid: int) -> set[str]:
    """The Fast DDS shared-memory files (its ports and segments) process ``pid`` has mapped."""
    with open(f"/proc/{pid}/maps") as maps:
        return {line.split()[-1] for line in maps if "/dev/shm/fastrtps_" in line}


def test_nodes_talk_udp_only_unless_told_otherwise(system):
    # the kills below once left a manager alive and deaf (docs/robustness.md, "Transport"): a
    # node opens no shared-memory port (what other processes would write into), and a user's
    # own Fast DDS profile stands. Each node alone on the domain: a node maps the ports of the
    # peers it writes to as well.
    for name, env, ports in (("udp", {}, False),
                             ("shm", {"FASTRTPS_DEFAULT_PROFILES_FILE": ""}, True)):
        proc = system.start(name, "simulator_bridge", f"bridge_name:={name}",
                            "evaluate_best:=false", env=env)  # "": Fast DDS's own defaults
        system.wait_log(name, "ready on")
        mapped = _shared_memory_maps(proc.pid)
        assert any("fastrtps_port" in f for f in mapped) == ports, (name, mapped)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0, system.log(name)


@pytest.mark.slow
def test_twenty_kills_and_a_stranger_change_nothing(system, ros_here, tmp_path):
    import rclpy

    from codesign_ros.evolution import run_codesign
    cfg = load_config(SMOKE, robots=ROBOTS, population_size=POPULATION)
    assert cfg.population_size - cfg.min_survivors == 1  # the bound above needs it
    reference = tmp_path / "reference"
    run_codesign(cfg, reference)
    out = tmp_path / "run"
    chaos = Chaos(system, out)
    claims = Claims(ros_here, WORKERS)
    rng = random.Random(2026)
    garbage = _garbage(ros_here, rng)
    for role in chaos.roles:
        chaos.start(role)
    schedule = ["manager"] * MANAGER_KILLS + ["sim1"] * BRIDGE_KILLS
    schedule += ["worker"] * (KILLS - len(schedule))
    rng.shuffle(schedule)
    system.wait_log(chaos.lives["manager"][-1][0], "waiting for trainer workers")

    last_round = [0.0]

    def spin():  # hear the run, and send the stranger's garbage four times a second
        if time.monotonic() - last_round[0] >= 0.25:
            last_round[0] = time.monotonic()
            garbage()
        rclpy.spin_once(ros_here, timeout_sec=0.05)

    def manager_alive(context: str) -> None:
        manager = chaos.current("manager")
        if manager.poll() is None:
            return
        log = chaos.log("manager")
        if manager.returncode == 0 and "run finished" in log:
            pytest.fail(f"set-up: the run finished {context}, before the schedule's kills were "
                        f"all done; ROBOTS = {ROBOTS} was meant to leave robots to train after "
                        f"the last kill:\n{log[-3000:]}")
        pytest.fail(f"the manager died by itself (exit {manager.returncode}) {context}:\n"
                    f"{log[-3000:]}")

    for k, role in enumerate(schedule):
        heard = len(claims.fresh)
        deadline = time.monotonic() + TRIGGER_TIMEOUT_S
        victim = None
        while victim is None:
            manager_alive(f"while kill {k + 1} of {KILLS} waited for a claimed lease")
            assert time.monotonic() < deadline, \
                f"no lease claimed in {TRIGGER_TIMEOUT_S} s:\n{chaos.log('manager')[-3000:]}"
            spin()
            for worker, _job, at in claims.fresh[heard:]:
                heard += 1
                claimer = worker if role == "worker" else role
                if at > chaos.started(worker):  # a claim of the worker's current life
                    victim = claimer
                    break
        proc = chaos.current(victim)
        if victim == "manager":
            manager_alive(f"at kill {k + 1} of {KILLS}")
        assert proc.poll() is None, f"{victim} died by itself:\n{chaos.log(victim)[-3000:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        chaos.start(victim)

    manager = chaos.current("manager")
    deadline = time.monotonic() + 400  # a hang guard
    while manager.poll() is None:
        assert time.monotonic() < deadline, chaos.log("manager")[-5000:]
        spin()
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
    status = json.loads((out / "status.json").read_text())
    dropped = status["dropped"]
    assert dropped.get("malformed result", 0) > 0 and dropped.get("malformed heartbeat", 0) > 0
    assert "dropped job weights" in "".join(chaos.log(w) for w in WORKERS)
    assert "dropped" in chaos.log("sim1")
    # killed workers' leases expired and their jobs went out again
    expired = log.count("expired (")
    released = len(re.findall(r"\(attempt [2-9]\d*\)", log))
    assert expired > 0 and released > 0, (expired, released)

    # the kills that happened, from each killed process's exit status
    left = system.stop_all(timeout=20)
    assert all(p.poll() is not None for p in system.procs.values()), left
    kills = {role: chaos.killed(role) for role in chaos.roles}
    workers = sum(kills[w] for w in WORKERS)
    print(f"\nchaos: kills {kills}, {sum(kills.values())} in all; leases expired {expired}; "
          f"jobs re-leased {released}; robots {ROBOTS}")
    assert kills["manager"] == MANAGER_KILLS and kills["sim1"] == BRIDGE_KILLS, kills
    assert workers == KILLS - MANAGER_KILLS - BRIDGE_KILLS, kills
    # and no process of the run ended any other way: each victim's SIGKILL, the last manager's
    # exit 0, the others' SIGINT at the end (stop_all)
    for role in chaos.roles:
        for name, _ in chaos.lives[role][:-1]:
            assert system.procs[name].returncode == -signal.SIGKILL, (name, role)
