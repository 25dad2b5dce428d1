"""Every parameter value the README documents works as typed on a `ros2 run` command line.

ROS reads `-p name:=value` as YAML, so `rerun:=off` arrives as the boolean false and
`lease_timeout_s:=3` as an integer; each node takes the value in its parameter's own type, and
a value of the wrong type is a one-line error like any other bad parameter. Real rclpy parses
the command lines here, in this process.
"""
import pytest

from codesign_ros.nodes import evolution_manager, simulator_bridge, trainer_worker
from codesign_ros.nodes.common import ParameterError, declare

NODES = {"evolution_manager": evolution_manager.PARAMETERS,
         "trainer_worker": trainer_worker.PARAMETERS,
         "simulator_bridge": simulator_bridge.PARAMETERS}

# (node, as typed after -p, the value the node must use): the README's commands and tables
DOCUMENTED = [
    ("evolution_manager", "task:=Thrower-v0", "Thrower-v0"),
    ("evolution_manager", "method:=gat-local", "gat-local"),
    ("evolution_manager", "config:=config/quick.yaml", "config/quick.yaml"),
    ("evolution_manager", "output_dir:=runs/ros", "runs/ros"),
    ("evolution_manager", "seed:=0", 0),
    ("evolution_manager", "population_size:=0", 0),
    ("evolution_manager", "robots:=0", 0),
    ("evolution_manager", "lease_timeout_s:=120", 120.0),
    ("evolution_manager", "lease_timeout_s:=3.0", 3.0),
    ("evolution_manager", "max_blob_bytes:=16777216", 16777216),
    ("evolution_manager", "exit_when_done:=true", True),
    ("evolution_manager", "rerun:=off", "off"),
    ("evolution_manager", "rerun:=save", "save"),
    ("evolution_manager", "rerun:=spawn", "spawn"),
    ("evolution_manager", "rerun:=connect", "connect"),
    ("evolution_manager", "rerun:=rerun+http://127.0.0.1:9876/proxy",
     "rerun+http://127.0.0.1:9876/proxy"),
    ("trainer_worker", "worker_name:=w1", "w1"),
    ("trainer_worker", "worker_name:=007", "007"),
    ("trainer_worker", "poll_period_s:=0.5", 0.5),
    ("trainer_worker", "weights_timeout_s:=30", 30.0),
    ("trainer_worker", "simulator_bridges:=sim1,sim2", "sim1,sim2"),
    ("trainer_worker", "bridge_timeout_s:=30", 30.0),
    ("trainer_worker", "retry_after_failure_s:=5", 5.0),
    ("trainer_worker", "runs:=/exp1,/exp2", "/exp1,/exp2"),
    ("trainer_worker", "runs:=auto", "auto"),
    ("trainer_worker", "stats_file:=runs/pool/w1.json", "runs/pool/w1.json"),
    ("simulator_bridge", "bridge_name:=bridge", "bridge"),
    ("simulator_bridge", "max_sessions:=16", 16),
    ("simulator_bridge", "session_timeout_s:=1800", 1800.0),
    ("simulator_bridge", "publish_period_s:=0", 0.0),
    ("simulator_bridge", "evaluate_best:=false", False),
    ("simulator_bridge", "eval_seed:=-1", -1),
    ("simulator_bridge", "record:=true", True),
    ("simulator_bridge", "record_dir:=recordings", "recordings"),
]


def _declare(node_name, *typed):
    import rclpy
    argv = ["prog", "--ros-args"] + [x for t in typed for x in ("-p", t)]
    context = rclpy.Context()
    rclpy.init(args=argv, context=context)
    node = rclpy.create_node(node_name, context=context)
    try:
        values = declare(node, NODES[node_name], argv)
        shown = {name: node.get_parameter(name).value for name in values}
        return values, shown
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


@pytest.mark.parametrize("node_name,typed,expected", DOCUMENTED,
                         ids=[f"{n}:{t}" for n, t, _ in DOCUMENTED])
def test_each_documented_value_works_as_typed(node_name, typed, expected):
    values, shown = _declare(node_name, typed)
    name = typed.split(":=")[0]
    assert values[name] == expected and type(values[name]) is type(expected)
    assert shown[name] == expected  # and `ros2 param get` shows what the node uses
    default = NODES[node_name][name][0]
    assert type(values[name]) is type(default)


def test_defaults_keep_their_types():
    values, _ = _declare("simulator_bridge")
    assert values == {k: d for k, (d, _) in simulator_bridge.PARAMETERS.items()}


@pytest.mark.parametrize("typed,why", [
    ("lease_timeout_s:=soon", "parameter lease_timeout_s must be a number, got 'soon'"),
    ("seed:=1.5", "parameter seed must be an integer, got 1.5"),
    ("exit_when_done:=maybe", "parameter exit_when_done must be true or false, got 'maybe'"),
    ("robots:=true", "parameter robots must be an integer, got True"),
])
def test_a_value_of_the_wrong_type_is_a_one_line_error(typed, why):
    with pytest.raises(ParameterError) as err:
        _declare("evolution_manager", typed)
    assert str(err.value) == why
