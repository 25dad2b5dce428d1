"""Start node processes and stop them by PID: `make run`, the benchmarks and the tests.

Every process runs on one ROS domain with discovery limited to this machine
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), logs to ``<logs>/<name>.log``, and is stopped
by its own PID: SIGINT first (a node then gives its leases back and saves), SIGKILL for one that
does not stop in time.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent  # the environment's console scripts: the nodes


class NodeProcesses:
    """The node processes one caller started, by name."""

    def __init__(self, logs: Path, domain: int | str, **env: str):
        self.logs = Path(logs)
        self.logs.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        ROS_DOMAIN_ID=str(domain), **env)
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, exe: str, *params: str, remaps=(), prefix=(),
              env: dict | None = None) -> subprocess.Popen:
        """Start console script ``exe`` as ``name`` with ``-p`` ``params`` and ``-r`` ``remaps``.

        ``prefix`` goes before the command (e.g. ``ip netns exec NS``, which execs the node, so
        the PID is still the node's); ``env`` adds to the processes' environment.
        """
        if name in self.procs and self.procs[name].poll() is None:
            raise ValueError(f"a process named {name!r} is already running")
        cmd = [*prefix, str(BIN / exe), "--ros-args"]
        cmd += [a for p in params for a in ("-p", p)] + [a for r in remaps for a in ("-r", r)]
        with open(self.log_path(name), "w") as log:
            self.procs[name] = subprocess.Popen(cmd, env={**self.env, **(env or {})},
                                                stdout=log, stderr=subprocess.STDOUT)
        return self.procs[name]

    def log_path(self, name: str) -> Path:
        return self.logs / f"{name}.log"

    def log(self, name: str) -> str:
        return self.log_path(name).read_text()

    def wait_log(self, name: str, text: str, timeout: float = 120) -> None:
        """Wait until ``name``'s log holds ``text``; RuntimeError after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while text not in self.log(name):
            if time.monotonic() > deadline:
                raise RuntimeError(f"{name} never logged {text!r}; see {self.log_path(name)}:\n"
                                   f"{self.log(name)[-3000:]}")
            time.sleep(0.05)

    def use_here(self) -> None:
        """Let this process's rclpy join the nodes' domain, on their transports.

        Call it before rclpy.init.
        """
        from codesign_ros.nodes.common import PROFILE_VARIABLES, use_node_transports
        os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                          ROS_DOMAIN_ID=self.env["ROS_DOMAIN_ID"],
                          **{k: self.env[k] for k in PROFILE_VARIABLES if k in self.env})
        use_node_transports()

    def stop_all(self, timeout: float = 30) -> list[str]:
        """Stop every process still running; return the names that needed SIGKILL."""
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        killed = []
        deadline = time.monotonic() + timeout
        for name, proc in self.procs.items():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                killed.append(name)
        return killed
