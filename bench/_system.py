"""Start and stop node processes for the benchmarks (private domain, localhost discovery)."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent
STAMP = re.compile(r"\[(\d+\.\d+)\]")


class Nodes:
    def __init__(self, logs: Path, domain: int):
        self.logs = logs
        self.logs.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        ROS_DOMAIN_ID=str(domain))
        self.procs: dict[str, subprocess.Popen] = {}

    def use_here(self) -> None:
        """Let this process's own rclpy join the same domain (call before rclpy.init)."""
        os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                          ROS_DOMAIN_ID=self.env["ROS_DOMAIN_ID"])

    def start(self, name: str, exe: str, *params: str) -> subprocess.Popen:
        cmd = [str(BIN / exe), "--ros-args"] + [a for p in params for a in ("-p", p)]
        self.procs[name] = subprocess.Popen(cmd, env=self.env, stdout=open(self.log(name), "w"),
                                            stderr=subprocess.STDOUT)
        return self.procs[name]

    def log(self, name: str) -> Path:
        return self.logs / f"{name}.log"

    def wait_log(self, name: str, text: str, timeout: float = 120) -> None:
        deadline = time.time() + timeout
        while text not in self.log(name).read_text():
            if time.time() > deadline:
                raise RuntimeError(f"{name} never logged {text!r}; see {self.log(name)}")
            time.sleep(0.05)

    def stamps(self, name: str, text: str) -> list[float]:
        """ROS log timestamps of the lines of ``name`` that contain ``text``."""
        return [float(STAMP.search(line).group(1)) for line in
                self.log(name).read_text().splitlines() if text in line and STAMP.search(line)]

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.procs.values():
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs.clear()
