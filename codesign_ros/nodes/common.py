"""Names, QoS and the start-up/shutdown shape every node shares."""
from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

# Relative names: in the default namespace they are /codesign/...; `--ros-args -r __ns:=/exp1`
# on every node of a system moves all of it to /exp1/codesign/..., apart from other systems.
GET_JOB = "codesign/get_job"            # std_srvs/Trigger -> job JSON (job.schema.json)
JOB_WEIGHTS = "codesign/job_weights"    # std_msgs/UInt8MultiArray, inherited initial weights
RESULTS = "codesign/results"            # std_msgs/UInt8MultiArray, trained weights + metadata
PROGRESS = "codesign/progress"          # std_msgs/String, heartbeat.schema.json
GENERATIONS = "codesign/generations"    # std_msgs/String, generation_report.schema.json
STATUS = "codesign/status"              # std_msgs/String, manager status JSON
BEST_ROBOT = "codesign/best_robot"      # std_msgs/UInt8MultiArray, best robot's weights (latched)
BEST = "codesign/best"                  # std_msgs/String, best.schema.json (latched)
POPULATION = "codesign/population"      # std_msgs/String, population.schema.json (latched)
NEWBORNS = "codesign/newborns"          # std_msgs/String, newborn.schema.json
EVALUATIONS = "codesign/evaluations"    # std_msgs/String, evaluation.schema.json


def sim_topic(bridge: str, leaf: str) -> str:
    """Topics of the simulator bridge called ``bridge``: codesign/sim/<bridge>/<leaf>."""
    return f"codesign/sim/{bridge}/{leaf}"

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
# What the manager takes from every worker: heartbeats (each worker, each second), results and
# get_job calls. A reader's KEEP_LAST history is one for all the writers, so a burst from many
# workers at once (a generation's start: every idle worker asks for a job; or the manager busy
# with a generation's bookkeeping for 0.1 s while 1,000 workers beat) overran depth 50 for the
# topics and the services' default 10 for get_job: the oldest were dropped unseen (a lost
# get_job call leaves its worker waiting 10 s; a lost result costs a lease's expiry and a
# retraining). 1000 holds a second of 1,000 workers' heartbeats; the depth is only a bound,
# memory is taken for what is actually queued. Writers keep their own depth (RELIABLE).
INBOX = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                   history=HistoryPolicy.KEEP_LAST)
# State a late joiner needs (the latest generation, pending job weights) is kept by DDS.
LATCHED = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     history=HistoryPolicy.KEEP_LAST)
# Only the newest sample matters to a late joiner (the best robot so far).
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL,
                    history=HistoryPolicy.KEEP_LAST)


class ParameterError(ValueError):
    """A parameter given a value of the wrong type (one line, like every bad parameter)."""


_ARGV: list[str] = []  # the command line of run_node: the text of each -p name:=value


def declare(node, parameters: dict, argv: list[str] | None = None) -> dict:
    """Declare {name: (default, description)} on ``node``; return {name: value}.

    Each value has the type of its default.

    Values typed on the command line reach ROS as YAML, so ``-p rerun:=off`` arrives as the
    boolean false and ``-p lease_timeout_s:=3`` as an integer. Parameters are declared with
    dynamic typing and then converted: a string parameter takes the text as typed, a float one
    an integer, an integer one a whole float; anything else is a ParameterError. ``argv``
    is the command line the node was started with (default: run_node's).
    """
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.parameter import Parameter
    values, fixed = {}, []
    for name, (default, doc) in parameters.items():
        given = node.declare_parameter(
            name, default, ParameterDescriptor(description=doc, dynamic_typing=True)).value
        values[name] = _coerce(name, given, default, _ARGV if argv is None else argv)
        if type(values[name]) is not type(given):
            fixed.append(Parameter(name, value=values[name]))
    if fixed:  # `ros2 param get` then shows what the node uses
        node.set_parameters(fixed)
    return values


def _coerce(name: str, value, default, argv: list[str]):
    kind = type(default)
    if isinstance(value, kind) and not (kind is not bool and isinstance(value, bool)):
        return value
    if kind is str:
        return _typed_text(name, argv) or (str(value).lower() if isinstance(value, bool)
                                     else str(value))
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is int and isinstance(value, float) and value.is_integer():
        return int(value)
    wanted = {bool: "true or false", int: "an integer", float: "a number"}.get(kind, kind.__name__)
    raise ParameterError(f"parameter {name} must be {wanted}, got {value!r}")


def _typed_text(name: str, argv: list[str]) -> str | None:
    """Return the text of the last ``-p [node:]name:=text`` on the command line, if any."""
    text = None
    for flag, arg in zip(argv, argv[1:]):
        if flag in ("-p", "--param") and ":=" in arg:
            key, _, value = arg.partition(":=")
            if key.rpartition(":")[2] == name:
                text = value
    return text


# What each node takes its DDS traffic on, unless the user's environment names a Fast DDS profile
# file: UDP only (data/fastdds_udp.xml). Fast DDS's default, and all that rmw_fastrtps
# allows with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (where FASTDDS_BUILTIN_TRANSPORTS is not
# read), also opens a shared-memory port per participant in /dev/shm, written by every process
# of the host and checked only by timeouts; with peers killed by SIGKILL on a busy machine such a
# port could stop delivering while its node lived (docs/robustness.md, "Transport").
PROFILE = Path(__file__).resolve().parent.parent / "data" / "fastdds_udp.xml"
PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def use_node_transports(environ=os.environ) -> str | None:
    """Point Fast DDS at the nodes' profile in ``environ`` unless a profile file is named there.

    Return the profile file Fast DDS will read (None: its own defaults, for a variable set to
    the empty string).
    """
    for name in PROFILE_VARIABLES:
        if name in environ:
            return environ[name] or None
    environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(PROFILE)
    return str(PROFILE)


def run_node(make_node, args=None) -> int:
    """Spin a node until it finishes or SIGINT/SIGTERM arrives.

    Then let it close (give leases back, save) while the context is still up, and shut down
    without a traceback. DDS runs on the nodes' transports (``use_node_transports``).
    """
    stop = []
    _ARGV[:] = list(sys.argv if args is None else args)
    use_node_transports()  # before rclpy.init: Fast DDS reads it when it makes the participant
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous = {s: signal.signal(s, lambda *_: stop.append(True))
                for s in (signal.SIGINT, signal.SIGTERM)}
    node = executor = None
    try:
        node = make_node()
        # one executor, the node added once: rclpy.spin_once(node) adds and removes the node on
        # every call, and each time the executor builds its wait set again and takes one
        # callback from it (about 0.1-0.3 ms a message, as much as a heartbeat's own work)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and not node.finished and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
        return node.exit_code
    finally:
        if executor is not None:
            executor.remove_node(node)
            executor.shutdown(timeout_sec=0)
        if node is not None:
            node.close()
            time.sleep(0.2)  # let DDS deliver what close() published
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)


def node_main(make_node, name: str, config_errors: tuple[type[Exception], ...] = (),
              args=None) -> None:
    """Run a node as its console script.

    A bad parameter (a ParameterError or one of ``config_errors``, raised while the node is
    built) exits 2 with a one-line message instead of a traceback.
    """
    try:
        code = run_node(make_node, args)
    except (ParameterError, *config_errors) as exc:
        print(f"{name}: {exc}", flush=True)
        code = 2
    raise SystemExit(code)
