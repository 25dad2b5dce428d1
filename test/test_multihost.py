"""Two hosts on one machine: manager and trainer worker in network namespaces of their own,
joined by a veth pair with private addresses. DDS runs over UDP on that link only (no shared
memory, no real network interface); the worker trains every robot of a run for the manager."""
import json
import os
import shutil
import subprocess

import pytest

from codesign_ros.nodes.processes import NodeProcesses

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


@pytest.mark.processes
def test_worker_in_another_namespace_trains_the_run(two_hosts, tmp_path):
    # DDS over UDP to the other namespace's address only (each namespace has its own loopback)
    nodes = NodeProcesses(tmp_path, 10 + os.getpid() % 80, FASTDDS_BUILTIN_TRANSPORTS="UDPv4")
    try:
        # `ip netns exec` execs the node: the PID is the node's own
        nodes.start("manager", "evolution_manager", "config:=config/smoke.yaml",
                    f"output_dir:={tmp_path / 'run'}", "robots:=3", "population_size:=3",
                    prefix=("ip", "netns", "exec", NS_A), env={"ROS_STATIC_PEERS": ADDR_B})
        nodes.start("worker", "trainer_worker", "worker_name:=host-b",
                    prefix=("ip", "netns", "exec", NS_B), env={"ROS_STATIC_PEERS": ADDR_A})
        assert nodes.procs["manager"].wait(timeout=300) == 0, nodes.log("manager")
    finally:
        nodes.stop_all(timeout=20)
    run = tmp_path / "run"
    assert json.loads((run / "summary.json").read_text())["robots_trained"] == 3
    robots = [json.loads(p.read_text()) for p in (run / "robots").glob("*.json")]
    assert [r["worker"] for r in robots] == ["host-b"] * 3
    # the weights and results really crossed the link
    assert _rx_bytes(NS_A, VETH_A) > 10_000 and _rx_bytes(NS_B, VETH_B) > 10_000
