import hashlib
import itertools
import os
from pathlib import Path

import numpy as np
import pytest

from codesign_ros.nodes.common import use_node_transports
from codesign_ros.nodes.processes import NodeProcesses

# DDS discovery stays on this machine, on ROS domains of the test run's own (README, the system
# of nodes). Under pytest-xdist every worker gets its own band of domains, so tests that run at
# the same time on different cores never see each other's nodes; the band's place is drawn from
# the run's id, so two test runs at once are unlikely to meet either.
# The scripts' own default domains (make run and run_system.py 42, experiments/codesign.py 61,
# the load and soak benchmarks 77) are left out, so a test never meets a run or a benchmark
# started beside it with its defaults.
_SCRIPT_DOMAINS = (42, 61, 77)
_DOMAINS = [d for d in range(10, 100) if d not in _SCRIPT_DOMAINS]
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID") or str(os.getpid())
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:])
_BAND = len(_DOMAINS) // max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
_OFFSET = int(hashlib.sha256(_RUN.encode()).hexdigest(), 16) % len(_DOMAINS)
_domains = itertools.count()


def _next_domain() -> int:
    """A ROS domain in 10..99, not a script's default, that no other worker of this run uses."""
    return _DOMAINS[(_OFFSET + _WORKER * _BAND + next(_domains) % _BAND) % len(_DOMAINS)]


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = str(_next_domain())
use_node_transports()  # this process's rclpy on the nodes' transports (docs/robustness.md)

PAPER_TASKS = ("Pusher-v1", "Thrower-v0", "Carrier-v1", "Catcher-v0")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# `make test-fast` leaves out the tests that start node or other long-lived processes or build
# the package (marked processes), that run whole co-designs (codesign) or learn (slow); the
# first two are marked here by the fixtures they use, the rest by hand.
_PROCESS_FIXTURES = {"system", "ros_here", "install", "finished_run",
                     "chains"}  # chains: experiments/lineage.py's pool of processes
_CODESIGN_FIXTURES = {"run_dir", "saved_run", "run_dirs", "summarized", "smoke_reference"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        fixtures = set(getattr(item, "fixturenames", ()))
        if _PROCESS_FIXTURES & fixtures:
            item.add_marker(pytest.mark.processes)
        if _CODESIGN_FIXTURES & fixtures:
            item.add_marker(pytest.mark.codesign)
    # the learning tests (minutes each) first, so that no core ends the run alone on one
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


class System(NodeProcesses):
    """Node processes on a ROS domain of this test worker's own, stopped by PID."""

    def __init__(self, tmp: Path):
        super().__init__(tmp, _next_domain())
        self.tmp = tmp


@pytest.fixture(scope="session")
def smoke_reference(tmp_path_factory) -> Path:
    """The single-process run of config/smoke.yaml that the systems of nodes must reproduce
    (one per test worker: it is a pure function of the config)."""
    from codesign_ros.config import load_config
    from codesign_ros.evolution import run_codesign
    out = tmp_path_factory.mktemp("smoke-reference")
    run_codesign(load_config("config/smoke.yaml"), out)
    return out


@pytest.fixture
def system(tmp_path):
    s = System(tmp_path)
    yield s
    s.stop_all(timeout=20)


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


class Claims:
    """The leases trainer workers claim, as they report them on /codesign/progress.

    A worker's first heartbeat under a lease token is its claim: it is then about to train
    that job. ``fresh`` lists (worker, job id, time heard), in the order heard. Heartbeats of
    workers not in ``workers`` (a test's own fake ones) and malformed messages are ignored.
    """

    def __init__(self, node, workers):
        from std_msgs.msg import String

        from codesign_ros.nodes.common import PROGRESS, RELIABLE
        self.node, self.workers = node, set(workers)
        self.tokens: set[str] = set()
        self.fresh: list[tuple[str, str, float]] = []
        node.create_subscription(String, PROGRESS, self._on_progress, RELIABLE)

    def _on_progress(self, msg) -> None:
        import time

        from codesign_ros.wire import WireError, decode_json
        try:
            beat = decode_json("heartbeat", msg.data)
        except WireError:
            return
        if beat["worker"] in self.workers and beat["state"] == "training" and \
                beat["lease_token"] not in self.tokens:
            self.tokens.add(beat["lease_token"])
            self.fresh.append((beat["worker"], beat["job_id"], time.monotonic()))

    def next(self, timeout: float = 120) -> tuple[str, str, float]:
        """Spin until a lease is claimed after this call; return that claim."""
        import time

        import rclpy
        seen, deadline = len(self.fresh), time.monotonic() + timeout
        while len(self.fresh) == seen:
            assert time.monotonic() < deadline, f"no lease claimed in {timeout} s"
            rclpy.spin_once(self.node, timeout_sec=0.05)
        return self.fresh[seen]
