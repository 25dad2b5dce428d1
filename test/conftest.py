import os

# DDS discovery stays on this machine, on a domain of the test run's own (README, the system of nodes).
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

import itertools  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

PAPER_TASKS = ("Pusher-v1", "Thrower-v0", "Carrier-v1", "Catcher-v0")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


BIN = Path(sys.executable).parent
_domains = itertools.count()


class System:
    """Starts nodes on a private ROS domain (localhost discovery) and stops them by PID."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        ROS_DOMAIN_ID=str(10 + (os.getpid() * 7 + next(_domains)) % 90))
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, exe: str, *params: str) -> subprocess.Popen:
        args = [str(BIN / exe), "--ros-args"]
        for p in params:
            args += ["-p", p]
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
