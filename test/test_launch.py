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
    from launch_ros.actions import Node
    nodes = [a for a in _nodes(workers="3") if isinstance(a, Node)]
    names = sorted(n.node_executable for n in nodes)
    assert names == ["evolution_manager", "simulator_bridge"] + ["trainer_worker"] * 3


def test_the_launch_ends_when_the_manager_exits():
    from launch.actions import EmitEvent, RegisterEventHandler
    from launch.events import Shutdown
    actions = _nodes(workers="2")
    manager = next(a for a in actions if getattr(a, "node_executable", "") == "evolution_manager")
    handlers = [a.event_handler for a in actions if isinstance(a, RegisterEventHandler)]
    assert len(handlers) == 1
    handler = handlers[0]
    assert handler.matches(_exited(manager)) and not handler.matches(_exited(actions[-1]))
    (emit,) = handler.handle(_exited(manager), launch.LaunchContext())
    assert isinstance(emit, EmitEvent) and isinstance(emit.event, Shutdown)


def _exited(action):
    from launch.events.process import ProcessExited
    return ProcessExited(action=action, name="x", cmd=["x"], cwd=None, env=None, pid=1,
                         returncode=0)


def test_launch_rejects_a_bad_worker_count():
    with pytest.raises(RuntimeError, match="workers must be an integer"):
        _nodes(workers="many")
