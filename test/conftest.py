import hashlib
import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

# DDS discovery stays on this machine, on ROS domains of the test run's own (README, the system
# of nodes). Under pytest-xdist every worker gets its own band of domains, so tests that run at
# the same time on different cores never see each other's nodes; the band's place is drawn from
# the run's id, so two test runs at once are unlikely to meet either.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID") or str(os.getpid())
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:])
_BAND = 90 // max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
_OFFSET = int(hashlib.sha256(_RUN.encode()).hexdigest(), 16) % 90
_domains = itertools.count()


def _next_domain() -> int:
    """A ROS domain in 10..99 that no other worker of this test run uses."""
    return 10 + (_OFFSET + _WORKER * _BAND + next(_domains) % _BAND) % 90


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = str(_next_domain())

PAPER_TASKS = ("Pusher-v1", "Thrower-v0", "Carrier-v1", "Catcher-v0")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


BIN = Path(sys.executable).parent
# Tests that start node or other long-lived processes, or build the package: `make test-fast`
# leaves them out (with the learning tests, marked slow).
_PROCESS_FIXTURES = {"system", "ros_here", "install"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _PROCESS_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.processes)


class System:
    """Starts nodes on a private ROS domain (localhost discovery) and stops them by PID."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        ROS_DOMAIN_ID=str(_next_domain()))
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, exe: str, *params: str, remaps=()) -> subprocess.Popen:
        args = [str(BIN / exe), "--ros-args"]
        for p in params:
            args += ["-p", p]
        for r in remaps:
            args += ["-r", r]
        log = open(self.tmp / f"{name}.log", "w")
        proc = subprocess.Popen(args, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def wait_log(self, name: str, text: str, timeout: float = 120) -> None:
        deadline = time.time() + timeout
        while time.time() < deadline:
            if text in self.log(name):
                return
            time.sleep(0.05)
        raise AssertionError(f"{name} never logged {text!r}:\n{self.log(name)}")

    def stop_all(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def system(tmp_path):
    s = System(tmp_path)
    yield s
    s.stop_all()


@pytest.fixture
def ros_here(system):
    """rclpy in the test process, on the system's domain; yields a node to talk through."""
    import rclpy
    old = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = system.env["ROS_DOMAIN_ID"]
    rclpy.init()
    node = rclpy.create_node("test_probe")
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        if old is None:
            os.environ.pop("ROS_DOMAIN_ID", None)
        else:
            os.environ["ROS_DOMAIN_ID"] = old
