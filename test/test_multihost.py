"""Hosts on one machine: nodes in network namespaces of their own, joined by veth pairs with
private addresses. DDS runs over UDP on those links only (no shared memory, no real network
interface). Two hosts: a worker trains every robot of a run for the manager on the other. Three
hosts: one runs two managers (two runs), the other two a worker each, one pool serving both."""
import json
import os
import shutil
import subprocess
from contextlib import contextmanager

import pytest

from codesign_ros import weights
from codesign_ros.config import load_config
from codesign_ros.evolution import run_codesign
from codesign_ros.nodes.processes import NodeProcesses

TAG = f"{os.getpid() % 10000}"
NS_A, NS_B = f"cdA{TAG}", f"cdB{TAG}"
VETH_A, VETH_B = f"cdva{TAG}", f"cdvb{TAG}"
NET = f"10.250.{os.getpid() % 250}"
ADDR_A, ADDR_B = f"{NET}.1", f"{NET}.2"
SMOKE = "config/smoke.yaml"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def _need_netns() -> None:
    if shutil.which("ip") is None or os.geteuid() != 0:
        pytest.skip("needs iproute2 and root for ip netns")


@pytest.fixture
def two_hosts():
    _need_netns()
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


@contextmanager
def _switched_hosts(names: str):
    """Yield {name: (netns, device, address)}: a host per letter of ``names``, each with a veth
    to a bridge in a switch namespace of its own (a LAN of these hosts, nothing else)."""
    switch = f"cdS{TAG}"
    net = f"10.251.{os.getpid() % 250}"
    hosts = {h: (f"cd{h.upper()}{TAG}", f"cdv{h}{TAG}", f"{net}.{i + 1}")
             for i, h in enumerate(names)}
    made = []
    try:
        try:
            _ip("netns", "add", switch)
        except subprocess.CalledProcessError as exc:
            pytest.skip(f"cannot create a network namespace here: {exc.stderr.strip()}")
        made.append(switch)
        _ip("-n", switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", switch, "link", "set", "br0", "up")
        for h, (ns, dev, addr) in hosts.items():
            _ip("netns", "add", ns)
            made.append(ns)
            port = f"cdp{h}{TAG}"  # the switch's end
            _ip("link", "add", dev, "type", "veth", "peer", "name", port)
            _ip("link", "set", dev, "netns", ns)
            _ip("link", "set", port, "netns", switch)
            _ip("-n", switch, "link", "set", port, "master", "br0")
            _ip("-n", switch, "link", "set", port, "up")
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield hosts
    finally:
        for ns in reversed(made):  # a namespace takes its devices (and their peers) with it
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        for h, (_, dev, _) in hosts.items():  # a pair made but not yet moved, if any
            for left in (dev, f"cdp{h}{TAG}"):
                subprocess.run(["ip", "link", "del", left], capture_output=True)


def _must_cross(run, worker: str | None = None) -> tuple[int, int]:
    """Bytes that had to cross a link in ``run`` (robots trained by ``worker``, or all): the
    trained weight blobs the manager stored, exactly as they arrived; and the tensor data of
    the inherited weights sent to the worker (an inheriting child's blob has its trained
    blob's tensors: same names, shapes and dtypes)."""
    results = inherited = 0
    for meta in (run / "robots").glob("*.json"):
        robot = json.loads(meta.read_text())
        if worker is not None and robot["worker"] != worker:
            continue
        blob = meta.with_suffix(".safetensors").read_bytes()
        results += len(blob)
        if robot["parent"] is not None:
            inherited += len(weights.data_section(blob))
    return results, inherited


def _rx_bytes(ns: str, dev: str) -> int:
    """Bytes received on ``dev`` (sysfs shows the devices of the namespace one runs in)."""
    return int(subprocess.run(["ip", "netns", "exec", ns, "cat",
                               f"/sys/class/net/{dev}/statistics/rx_bytes"],
                              check=True, capture_output=True, text=True).stdout)


@pytest.mark.processes
def test_worker_in_another_namespace_trains_the_run(two_hosts, tmp_path):
    # DDS over UDP to the other namespace's address only (each namespace has its own loopback)
    nodes = NodeProcesses(tmp_path, 10 + os.getpid() % 80)
    try:
        # `ip netns exec` execs the node: the PID is the node's own
        nodes.start("manager", "evolution_manager", "config:=config/smoke.yaml",
                    f"output_dir:={tmp_path / 'run'}", "robots:=4", "population_size:=3",
                    prefix=("ip", "netns", "exec", NS_A), env={"ROS_STATIC_PEERS": ADDR_B})
        nodes.start("worker", "trainer_worker", "worker_name:=host-b",
                    prefix=("ip", "netns", "exec", NS_B), env={"ROS_STATIC_PEERS": ADDR_A})
        assert nodes.procs["manager"].wait(timeout=300) == 0, nodes.log("manager")
    finally:
        nodes.stop_all(timeout=20)
    run = tmp_path / "run"
    assert json.loads((run / "summary.json").read_text())["robots_trained"] == 4
    robots = [json.loads(p.read_text()) for p in (run / "robots").glob("*.json")]
    assert [r["worker"] for r in robots] == ["host-b"] * 4
    # the results and the inherited weights really crossed the link
    results, inherited = _must_cross(run)
    assert inherited > 0  # gat-local: the fourth robot, a child, inherits
    assert _rx_bytes(NS_A, VETH_A) >= results and _rx_bytes(NS_B, VETH_B) >= inherited


@pytest.mark.processes
def test_two_hosts_of_workers_serve_two_runs_of_a_third_from_one_pool(smoke_reference,
                                                                     tmp_path):
    _need_netns()
    ref = {"/r1": smoke_reference, "/r2": tmp_path / "reference-seed1"}
    run_codesign(load_config(SMOKE, seed=1), ref["/r2"])
    out = {"/r1": tmp_path / "r1", "/r2": tmp_path / "r2"}
    with _switched_hosts("abc") as hosts:
        def on(h):  # start on host h, DDS over UDP to the other hosts' addresses only
            peers = ";".join(addr for k, (_, _, addr) in hosts.items() if k != h)
            return {"prefix": ("ip", "netns", "exec", hosts[h][0]),
                    "env": {"ROS_STATIC_PEERS": peers}}

        nodes = NodeProcesses(tmp_path, 10 + os.getpid() % 80)
        try:
            for ns, seed in (("/r1", 0), ("/r2", 1)):  # host a: two runs
                nodes.start(f"manager{ns[1:]}", "evolution_manager", f"config:={SMOKE}",
                            f"seed:={seed}", f"output_dir:={out[ns]}", "rerun:=off",
                            remaps=(f"__ns:={ns}",), **on("a"))
            for h in "bc":  # hosts b and c: the pool
                nodes.start(f"worker-{h}", "trainer_worker", f"worker_name:=host-{h}",
                            "runs:=/r1,/r2", f"stats_file:={tmp_path / f'stats-{h}.json'}",
                            **on(h))
            for ns in out:
                assert nodes.procs[f"manager{ns[1:]}"].wait(timeout=300) == 0, \
                    nodes.log(f"manager{ns[1:]}")
        finally:
            assert nodes.stop_all(timeout=30) == []  # the workers stop on SIGINT
        rx = {h: _rx_bytes(ns, dev) for h, (ns, dev, _) in hosts.items()}
    budget = load_config(SMOKE).budget
    for ns in out:
        assert (out[ns] / "generations.jsonl").read_text() == \
            (ref[ns] / "generations.jsonl").read_text(), ns
        robots = [json.loads(p.read_text()) for p in (out[ns] / "robots").glob("*.json")]
        assert sorted(r["id"] for r in robots) == list(range(budget)), ns
        assert {r["worker"] for r in robots} <= {"host-b", "host-c"}, ns
    stats = {h: json.loads((tmp_path / f"stats-{h}.json").read_text()) for h in "bc"}
    served = {ns: sum(s["jobs_by_run"].get(ns, 0) for s in stats.values()) for ns in out}
    assert served == {"/r1": budget, "/r2": budget}, stats  # each robot trained once
    for h in "bc":
        assert "Traceback" not in nodes.log(f"worker-{h}")
    # the results (to host a) and each job's inherited weights (to its worker) crossed the links
    assert rx["a"] >= sum(_must_cross(out[ns])[0] for ns in out), rx
    for h in "bc":
        inherited = sum(_must_cross(out[ns], f"host-{h}")[1] for ns in out)
        assert rx[h] >= inherited, (h, inherited, rx)
    assert sum(_must_cross(out[ns])[1] for ns in out) > 0
    busy = sum(s["busy_s"] for s in stats.values()) / sum(s["alive_s"] for s in stats.values())
    print(f"\nthree hosts, two runs, one pool of 2: busy {busy:.1%}; jobs "
          f"{ {h: s['jobs_by_run'] for h, s in stats.items()} }")
    assert 0 < busy <= 1
