"""simulator_bridge: EvoGym behind ROS, for remote trainers and for watching robots.

    ros2 run codesign_ros simulator_bridge [--ros-args -p bridge_name:=sim1]

Topics (``NS`` = /codesign/sim/<bridge_name>):
  NS/requests      std_msgs/UInt8MultiArray  in:  sessions of environments for remote trainers
  NS/replies       std_msgs/UInt8MultiArray  out: their answers (sim_request / sim_reply schemas)
  NS/node_features std_msgs/Float32MultiArray [node, feature] graph observation
  NS/edges         std_msgs/Float32MultiArray [edge, (src, dst, dx, dy)]
  NS/points        std_msgs/Float32MultiArray [node, (x, y)] point-mass world positions
  NS/step          std_msgs/String  sim_step JSON: reward, done, return of the shown step
  NS/markers       visualization_msgs/MarkerArray, the scene voxel by voxel
  NS/actions       std_msgs/Float32MultiArray [actuator] the targets the simulator got (0.6-1.6)
  NS/evaluate      std_msgs/UInt8MultiArray  in: a robot's weights; the bridge plays it once
  /codesign/best_robot   in: the manager's best robot of each generation (evaluated by default)
  /codesign/evaluations  std_msgs/String evaluation JSON, one per evaluated robot

A remote trainer opens a session (a batch of environments of one robot), resets and steps it
with one message per batched step, and closes it; the answer to every request is cached, so a
trainer that missed an answer asks again with the same seq and gets the same reply. The shown
graph observation is the latest session's first environment (every ``publish_period_s``), or
every step of an evaluation.

Every evaluation is recorded (``record``, ``record_dir``) to one MCAP file,
``gen0003-robot0017.mcap``: each step's markers, points, node features, edges, actions and step
JSON on the topics above, at log time = simulated time (step t at t * SIM_DT), with the robot's
run metadata (task, method, robot_id, parent, body, generation, fitness, seed, ...) in the
file's metadata record. Training sessions are never recorded. An evaluation's messages are
stamped with its simulated time, live and recorded alike, so the file holds exactly what was
published; ``replay`` plays it back.

The node wires four parts, one file each: the session server (bridge_sessions), what users see
(bridge_display), the evaluation player (bridge_evaluations) and its recordings
(bridge_recordings).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray

from .. import weights
from ..envs import action_to_sim
from ..wire import DEFAULT_MAX_BLOB, WireError, check_blob, encode_json
from .bridge_display import LiveDisplay
from .bridge_evaluations import EvaluationPlayer
from .bridge_recordings import EvaluationRecordings
from .bridge_sessions import Session, SessionServer
from .common import (
    BEST_ROBOT,
    EVALUATIONS,
    LATCHED,
    LATEST,
    RELIABLE,
    STATUS,
    declare,
    node_main,
    sim_topic,
)

PARAMETERS = {
    "bridge_name": ("bridge", "topics live under /codesign/sim/<bridge_name>/"),
    "max_sessions": (16, "open sessions at most (the least recently used is closed)"),
    "session_timeout_s": (1800.0, "a session idle this long is closed (its trainer is gone); "
                          "longer than any pause between a job's evaluations"),
    "publish_period_s": (0.2, "how often a training session's state is shown; 0: never"),
    "evaluate_best": (True, "play the best robot of every generation (/codesign/best_robot)"),
    "eval_seed": (-1, "seed of evaluation episodes; -1: the robot's own (its training eval)"),
    "max_blob_bytes": (DEFAULT_MAX_BLOB, "largest request or weight blob accepted"),
    "record": (True, "record every evaluation rollout to an MCAP file in record_dir "
                     "(training sessions are never recorded)"),
    "record_dir": ("", "folder of the evaluation recordings (gen<G>-robot<R>.mcap); empty: "
                       "the run folder's recordings/ of the run this bridge serves, when this "
                       "machine has it (the robot's header names it), else ./recordings"),
    "max_waiting_evaluations": (8, "robots waiting to be evaluated at most; beyond, the "
                                   "oldest is dropped (logged)"),
}



class SimulatorBridge(Node):
    def __init__(self):
        super().__init__("simulator_bridge")
        p = declare(self, PARAMETERS)
        self.finished, self.exit_code = False, 0
        torch.set_num_threads(1)  # one robot's forward pass: threads only add overhead
        self.name = p["bridge_name"]
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"bridge_name must be letters, digits and _, got {self.name!r}")
        self.session_timeout = float(p["session_timeout_s"])
        self.publish_period = float(p["publish_period_s"])
        self.max_blob = int(p["max_blob_bytes"])
        record_dir = Path(p["record_dir"]) if str(p["record_dir"]).strip() else None
        self.last_shown = 0.0
        self.display = LiveDisplay(self, self.name)
        self.sessions = SessionServer(int(p["max_sessions"]), self.max_blob, self._log,
                                      self._show_training)
        recordings = (EvaluationRecordings(self.name, record_dir, self.display.topics, self._log)
                      if p["record"] else None)
        self.player = EvaluationPlayer(self.name, int(p["eval_seed"]), self.display,
                                       recordings, self._report, self._log,
                                       int(p["max_waiting_evaluations"]))
        self.create_subscription(String, STATUS, self.on_status, LATCHED)
        self.pub_reply = self.create_publisher(UInt8MultiArray, sim_topic(self.name, "replies"),
                                               RELIABLE)
        self.pub_eval = self.create_publisher(String, EVALUATIONS, LATCHED)
        self.create_subscription(UInt8MultiArray, sim_topic(self.name, "requests"),
                                 self.on_request, RELIABLE)
        self.create_subscription(UInt8MultiArray, sim_topic(self.name, "evaluate"),
                                 self.on_evaluate, RELIABLE)
        if p["evaluate_best"]:
            self.create_subscription(UInt8MultiArray, BEST_ROBOT, self.on_evaluate, LATEST)
        self.create_timer(5.0, lambda: self.sessions.expire(self.session_timeout))
        self.eval_timer = self.create_timer(0.001, self.on_eval_step)
        self.eval_timer.cancel()
        self.get_logger().info(
            f"simulator bridge {self.name} ready on "
            f"{self.resolve_topic_name(sim_topic(self.name, 'requests'))}; "
            "evaluations " + ("not recorded" if recordings is None else "recorded to " + (
                str(record_dir.resolve()) if record_dir is not None else
                "the run folder's recordings/ (or ./recordings)")))

    def _log(self, level: str, text: str) -> None:
        # rclpy wants one severity per call site: one call per level
        logger = self.get_logger()
        if level == "error":
            logger.error(text)
        elif level == "warning":
            logger.warning(text)
        else:
            logger.info(text)

    # ---- remote sessions ---------------------------------------------------------------------
    def on_request(self, msg: UInt8MultiArray) -> None:
        reply = self.sessions.handle(bytes(msg.data))
        if reply is not None:
            out = UInt8MultiArray()
            out.data = reply
            self.pub_reply.publish(out)

    def _show_training(self, sid: str, session: Session, step, actions: np.ndarray) -> None:
        """Show a training session's first environment, every publish_period_s at most."""
        if self.publish_period <= 0 or self.player.current is not None:
            return
        now = time.monotonic()
        if now - self.last_shown < self.publish_period:
            return
        self.last_shown = now
        envs = session.envs
        self.display.show(sid, session.robot_id, envs,
                          action_to_sim(actions[0], envs.spec.action_mode),
                          float(step.rewards[0]), bool(step.terminated[0]),
                          bool(step.truncated[0]), float(session.returns[0]),
                          self.get_clock().now().nanoseconds * 1e-9)

    # ---- evaluations -------------------------------------------------------------------------
    def on_evaluate(self, msg: UInt8MultiArray) -> None:
        blob = bytes(msg.data)
        try:
            meta = check_blob(blob, self.max_blob)
            weights.from_bytes(blob)  # fails here, not later, on a bad robot
        except (WireError, weights.WeightsError) as exc:
            self.get_logger().error(f"dropped a robot to evaluate: {exc}")
            return
        self.player.add(blob, meta)
        if self.player.current is not None:
            self.eval_timer.reset()

    def on_status(self, msg: String) -> None:
        """Learn the run id of the manager in this namespace: recordings go to its folder."""
        try:
            run_id = json.loads(msg.data).get("run_id")
        except (ValueError, AttributeError):
            return
        if isinstance(run_id, str) and run_id != self.player.served_run:
            self.player.served_run = run_id
            self.get_logger().info(f"serving run {run_id}")

    def on_eval_step(self) -> None:
        if not self.player.step():
            self.eval_timer.cancel()

    def _report(self, report: dict) -> None:
        self.pub_eval.publish(String(data=encode_json("evaluation", report)))

    def close(self) -> None:
        self.player.close()
        self.sessions.close()


def main(args=None):
    node_main(SimulatorBridge, "simulator_bridge", (ValueError,), args)


if __name__ == "__main__":
    main()
