"""The Jazzy launch file: N workers beside the manager and the bridge (needs `launch`)."""
import importlib.util
from pathlib import Path

import pytest

launch = pytest.importorskip("launch", reason="ROS 2 launch is not installed here")
pytest.importorskip("launch_ros", reason="launch_ros is not installed here")

LAUNCH_FILE = Path(__file__).resolve().parents[1] / "launch" / "codesign.launch.py"


def _nodes(**args):
    spec = importlib.util.spec_from_file_location("codesign_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    context = launch.LaunchContext()
    for name, value in args.items():
        context.launch_configurations[name] = value
    nodes = []
    for entity in description.entities:
        for action in entity.visit(context) or []:
            nodes.append(action)
    return nodes


def test_launch_starts_n_workers_a_manager_and_a_bridge():
    nodes = _nodes(workers="3")
    names = sorted(n.node_executable for n in nodes)
    assert names == ["evolution_manager", "simulator_bridge"] + ["trainer_worker"] * 3


def test_launch_rejects_a_bad_worker_count():
    with pytest.raises(RuntimeError, match="workers must be an integer"):
        _nodes(workers="many")
