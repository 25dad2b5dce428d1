"""Names, QoS and the start-up/shutdown shape every node shares."""
from __future__ import annotations

import signal
import time

import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

GET_JOB = "/codesign/get_job"            # std_srvs/Trigger -> job JSON (job.schema.json)
JOB_WEIGHTS = "/codesign/job_weights"    # std_msgs/UInt8MultiArray, inherited initial weights
RESULTS = "/codesign/results"            # std_msgs/UInt8MultiArray, trained weights + metadata
PROGRESS = "/codesign/progress"          # std_msgs/String, heartbeat.schema.json
GENERATIONS = "/codesign/generations"    # std_msgs/String, generation_report.schema.json
STATUS = "/codesign/status"              # std_msgs/String, manager status JSON
BEST_ROBOT = "/codesign/best_robot"      # std_msgs/UInt8MultiArray, best robot's weights (latched)
BEST = "/codesign/best"                  # std_msgs/String, best.schema.json (latched)
POPULATION = "/codesign/population"      # std_msgs/String, population.schema.json (latched)
NEWBORNS = "/codesign/newborns"          # std_msgs/String, newborn.schema.json
EVALUATIONS = "/codesign/evaluations"    # std_msgs/String, evaluation.schema.json


def sim_topic(bridge: str, leaf: str) -> str:
    """Topics of the simulator bridge called ``bridge``: /codesign/sim/<bridge>/<leaf>."""
    return f"/codesign/sim/{bridge}/{leaf}"

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                      history=HistoryPolicy.KEEP_LAST)
# State a late joiner needs (the latest generation, pending job weights) is kept by DDS.
LATCHED = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     history=HistoryPolicy.KEEP_LAST)
# Only the newest sample matters to a late joiner (the best robot so far).
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL,
                    history=HistoryPolicy.KEEP_LAST)


def declare(node, parameters: dict) -> dict:
    """Declare {name: (default, description)} on ``node``; return {name: value}."""
    from rcl_interfaces.msg import ParameterDescriptor
    return {name: node.declare_parameter(name, default,
                                         ParameterDescriptor(description=doc)).value
            for name, (default, doc) in parameters.items()}


def run_node(make_node, args=None) -> int:
    """Spin a node until it finishes or SIGINT/SIGTERM arrives; then let it close (give leases
    back, save) while the context is still up, and shut down without a traceback."""
    stop = []
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous = {s: signal.signal(s, lambda *_: stop.append(True))
                for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        node = make_node()
        while not stop and not node.finished and rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
        return node.exit_code
    finally:
        if node is not None:
            node.close()
            time.sleep(0.2)  # let DDS deliver what close() published
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)


def node_main(make_node, name: str, config_errors: tuple[type[Exception], ...] = (),
              args=None) -> None:
    """A node's console script: run it; a bad parameter (one of ``config_errors``, raised
    while the node is built) exits 2 with a one-line message instead of a traceback."""
    try:
        code = run_node(make_node, args)
    except config_errors as exc:
        print(f"{name}: {exc}", flush=True)
        code = 2
    raise SystemExit(code)
