"""Node processes for the benchmarks (codesign_ros.nodes.processes), and their log stamps."""
from __future__ import annotations

import re

from codesign_ros.nodes.processes import NodeProcesses

STAMP = re.compile(r"\[(\d+\.\d+)\]")


class Nodes(NodeProcesses):
    def stamps(self, name: str, text: str) -> list[float]:
        """ROS log timestamps of the lines of ``name`` that contain ``text``."""
        return [float(STAMP.search(line).group(1)) for line in
                self.log(name).splitlines() if text in line and STAMP.search(line)]

    def stop(self) -> None:
        self.stop_all()
        self.procs.clear()

