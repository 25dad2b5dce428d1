"""Two hosts on one machine: manager and trainer worker in network namespaces of their own,
joined by a veth pair with private addresses. DDS runs over UDP on that link only (no shared
memory, no real network interface); the worker trains every robot of a run for the manager."""
import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent
TAG = f"{os.getpid() % 10000}"
NS_A, NS_B = f"cdA{TAG}", f"cdB{TAG}"
VETH_A, VETH_B = f"cdva{TAG}", f"cdvb{TAG}"
NET = f"10.250.{os.getpid() % 250}"
ADDR_A, ADDR_B = f"{NET}.1", f"{NET}.2"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("needs iproute2 and root for ip netns")
    try:
        _ip("netns", "add", NS_A)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot create a network namespace here: {exc.stderr.strip()}")
    try:
        _ip("netns", "add", NS_B)
        _ip("link", "add", VETH_A, "type", "veth", "peer", "name", VETH_B)
        for ns, dev, addr in ((NS_A, VETH_A, ADDR_A), (NS_B, VETH_B, ADDR_B)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield
    finally:
        for ns in (NS_A, NS_B):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _rx_bytes(ns: str, dev: str) -> int:
    """Bytes received on ``dev`` (sysfs shows the devices of the namespace one runs in)."""
    return int(subprocess.run(["ip", "netns", "exec", ns, "cat",
                               f"/sys/class/net/{dev}/statistics/rx_bytes"],
                              check=True, capture_output=True, text=True).stdout)


def test_worker_in_another_namespace_trains_the_run(two_hosts, tmp_path):
    domain = str(10 + os.getpid() % 80)
    procs, logs = {}, {}

    def start(name, ns, peer, exe, *params):
        env = dict(os.environ, ROS_DOMAIN_ID=domain, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                   ROS_STATIC_PEERS=peer, FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
        args = ["ip", "netns", "exec", ns, str(BIN / exe), "--ros-args"]
        for p in params:
            args += ["-p", p]
        logs[name] = tmp_path / f"{name}.log"
        # `ip netns exec` execs the node: the PID is the node's own
        procs[name] = subprocess.Popen(args, env=env, stdout=open(logs[name], "w"),
                                       stderr=subprocess.STDOUT)

    try:
        start("manager", NS_A, ADDR_B, "evolution_manager", "config:=config/smoke.yaml",
              f"output_dir:={tmp_path / 'run'}", "robots:=3", "population_size:=3")
        start("worker", NS_B, ADDR_A, "trainer_worker", "worker_name:=host-b")
        assert procs["manager"].wait(timeout=300) == 0, logs["manager"].read_text()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    run = tmp_path / "run"
    assert json.loads((run / "summary.json").read_text())["robots_trained"] == 3
    robots = [json.loads(p.read_text()) for p in (run / "robots").glob("*.json")]
    assert [r["worker"] for r in robots] == ["host-b"] * 3
    # the weights and results really crossed the link
    assert _rx_bytes(NS_A, VETH_A) > 10_000 and _rx_bytes(NS_B, VETH_B) > 10_000
