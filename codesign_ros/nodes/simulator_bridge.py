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
  NS/evaluate      std_msgs/UInt8MultiArray  in: a robot's weights; the bridge plays it once
  /codesign/best_robot   in: the manager's best robot of each generation (evaluated by default)
  /codesign/evaluations  std_msgs/String evaluation JSON, one per evaluated robot

A remote trainer opens a session (a batch of environments of one robot), resets and steps it
with one message per batched step, and closes it; the answer to every request is cached, so a
trainer that missed an answer asks again with the same seq and gets the same reply. The shown
graph observation is the latest session's first environment (every ``publish_period_s``), or
every step of an evaluation.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch
from rclpy.node import Node
from std_msgs.msg import Float32MultiArray, String, UInt8MultiArray
from visualization_msgs.msg import MarkerArray

from .. import weights
from ..envs import EDGE_SCALE
from ..morphology import body_from_hash
from ..simulation import EnvSpec, LocalEnvs
from ..wire import (
    DEFAULT_MAX_BLOB,
    WireError,
    check_blob,
    decode_tensors,
    encode_json,
    encode_tensors,
)
from .common import BEST_ROBOT, EVALUATIONS, LATCHED, LATEST, RELIABLE, declare, run_node, sim_topic
from .views import SceneMarkers, matrix

PARAMETERS = {
    "bridge_name": ("bridge", "topics live under /codesign/sim/<bridge_name>/"),
    "max_sessions": (16, "open sessions at most (the least recently used is closed)"),
    "session_timeout_s": (300.0, "a session idle this long is closed (its trainer is gone)"),
    "publish_period_s": (0.2, "how often a training session's state is shown; 0: never"),
    "evaluate_best": (True, "play the best robot of every generation (/codesign/best_robot)"),
    "eval_seed": (-1, "seed of evaluation episodes; -1: the robot's own (its training eval)"),
    "max_blob_bytes": (DEFAULT_MAX_BLOB, "largest request or weight blob accepted"),
}


@dataclass
class Session:
    envs: LocalEnvs
    robot_id: int | None
    seq: int = -1
    reply: bytes = b""
    used: float = field(default_factory=time.monotonic)
    returns: np.ndarray | None = None


@dataclass
class Evaluation:
    model: object
    meta: dict
    envs: LocalEnvs
    obs: np.ndarray
    seed: int
    t: int = 0
    total: float = 0.0


class SimulatorBridge(Node):
    def __init__(self):
        super().__init__("simulator_bridge")
        p = declare(self, PARAMETERS)
        self.finished, self.exit_code = False, 0
        self.name = p["bridge_name"]
        self.max_sessions = int(p["max_sessions"])
        self.session_timeout = float(p["session_timeout_s"])
        self.publish_period = float(p["publish_period_s"])
        self.eval_seed = int(p["eval_seed"])
        self.max_blob = int(p["max_blob_bytes"])
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"bridge_name must be letters, digits and _, got {self.name!r}")
        self.sessions: dict[str, Session] = {}
        self.evals: deque[tuple[bytes, dict]] = deque(maxlen=8)
        self.current: Evaluation | None = None
        self.markers = SceneMarkers()
        self.last_shown = 0.0
        topic = lambda leaf: sim_topic(self.name, leaf)  # noqa: E731
        self.pub_reply = self.create_publisher(UInt8MultiArray, topic("replies"), RELIABLE)
        self.pub_nodes = self.create_publisher(Float32MultiArray, topic("node_features"), 10)
        self.pub_edges = self.create_publisher(Float32MultiArray, topic("edges"), 10)
        self.pub_points = self.create_publisher(Float32MultiArray, topic("points"), 10)
        self.pub_step = self.create_publisher(String, topic("step"), 10)
        self.pub_markers = self.create_publisher(MarkerArray, topic("markers"), 10)
        self.pub_eval = self.create_publisher(String, EVALUATIONS, LATCHED)
        self.create_subscription(UInt8MultiArray, topic("requests"), self.on_request, RELIABLE)
        self.create_subscription(UInt8MultiArray, topic("evaluate"), self.on_evaluate, RELIABLE)
        if p["evaluate_best"]:
            self.create_subscription(UInt8MultiArray, BEST_ROBOT, self.on_evaluate, LATEST)
        self.create_timer(5.0, self.on_expire)
        self.eval_timer = self.create_timer(0.001, self.on_eval_step)
        self.eval_timer.cancel()
        self.get_logger().info(f"simulator bridge {self.name} ready on {topic('requests')}")

    # ---- remote sessions ---------------------------------------------------------------------
    def on_request(self, msg: UInt8MultiArray) -> None:
        try:
            req, tensors = decode_tensors("sim_request", bytes(msg.data), self.max_blob)
        except WireError as exc:
            self.get_logger().error(f"dropped a request: {exc}")
            return
        sid, seq = req["session"], req["seq"]
        session = self.sessions.get(sid)
        if session is not None and seq == session.seq:
            self._send(session.reply)  # the trainer missed our answer: the same again
            return
        if session is not None and seq < session.seq:
            return  # a stale retransmission
        try:
            header, out = self._serve(req, tensors)
            reply = encode_tensors("sim_reply", {"schema": "codesign_ros/sim_reply/1",
                                                 "session": sid, "seq": seq, "ok": True,
                                                 "error": None, **header}, out)
        except (ValueError, KeyError, RuntimeError) as exc:
            self.get_logger().error(f"session {sid} {req['op']} #{seq} failed: {exc}")
            reply = encode_tensors("sim_reply", {"schema": "codesign_ros/sim_reply/1",
                                                 "session": sid, "seq": seq, "ok": False,
                                                 "error": str(exc)}, {})
        session = self.sessions.get(sid)
        if session is not None:
            session.seq, session.reply, session.used = seq, reply, time.monotonic()
        self._send(reply)

    def _serve(self, req: dict, tensors: dict) -> tuple[dict, dict]:
        sid, op = req["session"], req["op"]
        if op == "open":
            if "spec" not in req:
                raise ValueError("an open request needs a spec")
            if sid in self.sessions:
                self.sessions.pop(sid).envs.close()
            while len(self.sessions) >= self.max_sessions:
                oldest = min(self.sessions, key=lambda k: self.sessions[k].used)
                self.get_logger().warning(f"closing session {oldest}: too many sessions")
                self.sessions.pop(oldest).envs.close()
            envs = LocalEnvs(EnvSpec(**req["spec"]))
            self.sessions[sid] = Session(envs, req.get("robot_id"))
            self.get_logger().info(f"session {sid}: {envs.num_envs} x {req['spec']['task']} "
                                   f"for robot {req.get('robot_id')}")
            return {"num_actuators": envs.envs[0].num_actuators}, {}
        session = self.sessions.get(sid)
        if session is None:
            raise ValueError(f"no open session {sid!r} (closed, expired or never opened)")
        if op == "close":
            self.sessions.pop(sid).envs.close()
            return {}, {}
        envs = session.envs
        if op == "reset":
            seeds = tensors.get("seeds")
            obs = envs.reset(None if seeds is None else [int(s) for s in seeds])
            session.returns = np.zeros(envs.num_envs)
            return {}, {"obs": obs}
        actions = tensors.get("actions")
        if actions is None or actions.dtype != np.float32:
            raise ValueError("a step request needs a float32 tensor 'actions'")
        if envs.flats[0] is None:
            raise ValueError("step before reset")
        step = envs.step(actions)
        session.returns += step.rewards
        self._show_training(sid, session, step)
        session.returns[step.terminated | step.truncated] = 0.0
        return {}, {"obs": step.obs, "rewards": step.rewards,
                    "terminated": step.terminated.astype(np.uint8),
                    "truncated": step.truncated.astype(np.uint8), "final_obs": step.final_obs}

    def _send(self, reply: bytes) -> None:
        msg = UInt8MultiArray()
        msg.data = reply
        self.pub_reply.publish(msg)

    def on_expire(self) -> None:
        now = time.monotonic()
        for sid in [k for k, s in self.sessions.items() if now - s.used > self.session_timeout]:
            self.get_logger().warning(f"closing idle session {sid}")
            self.sessions.pop(sid).envs.close()

    # ---- what users see ----------------------------------------------------------------------
    def _show_training(self, sid: str, session: Session, step) -> None:
        if self.publish_period <= 0 or self.current is not None:
            return
        now = time.monotonic()
        if now - self.last_shown < self.publish_period:
            return
        self.last_shown = now
        self._show(sid, session.robot_id, session.envs, float(step.rewards[0]),
                   bool(step.terminated[0]), bool(step.truncated[0]), float(session.returns[0]))

    def _show(self, sid, robot_id, envs: LocalEnvs, reward, terminated, truncated, ret) -> None:
        env = envs.envs[0]
        feats = env.graph_obs(envs.flats[0])
        src, dst = env.graph.edge_index
        d = env.graph.edge_features(feats[:, :2]) * EDGE_SCALE
        edges = np.stack([src, dst, d[:, 0], d[:, 1]], axis=1)
        self.pub_nodes.publish(matrix(feats, ("node", "feature")))
        self.pub_edges.publish(matrix(edges, ("edge", "src_dst_dx_dy")))
        self.pub_points.publish(matrix(env.point_positions(), ("node", "xy")))
        now = self.get_clock().now().nanoseconds * 1e-9
        self.pub_markers.publish(self.markers(env.scene(), now))
        self.pub_step.publish(String(data=encode_json("sim_step", {
            "schema": "codesign_ros/sim_step/1", "bridge": self.name, "session": sid,
            "robot_id": robot_id, "t": env._t, "reward": reward, "terminated": terminated,
            "truncated": truncated, "episode_return": ret})))

    # ---- evaluations -------------------------------------------------------------------------
    def on_evaluate(self, msg: UInt8MultiArray) -> None:
        blob = bytes(msg.data)
        try:
            meta = check_blob(blob, self.max_blob)
            weights.from_bytes(blob)  # fails here, not later, on a bad robot
        except (WireError, weights.WeightsError) as exc:
            self.get_logger().error(f"dropped a robot to evaluate: {exc}")
            return
        self.evals.append((blob, meta))
        if self.current is None:
            self._next_eval()

    def _next_eval(self) -> None:
        self.current = None
        while self.evals and self.current is None:
            blob, meta = self.evals.popleft()
            try:
                model = weights.from_bytes(blob)
                seed = self.eval_seed if self.eval_seed >= 0 else int(meta.get("eval_seed", 0))
                envs = LocalEnvs(EnvSpec(meta["task"], body_from_hash(meta["body"]).tolist(), 1,
                                         model.obs_kind, meta.get("action_mode", "centered")))
                self.current = Evaluation(model.eval(), meta, envs, envs.reset([seed]), seed)
            except (ValueError, KeyError, RuntimeError) as exc:
                self.get_logger().error(f"cannot evaluate robot {meta.get('robot_id')}: {exc}")
        if self.current is not None:
            self.eval_timer.reset()
        else:
            self.eval_timer.cancel()

    def on_eval_step(self) -> None:
        ev = self.current
        if ev is None:
            self.eval_timer.cancel()
            return
        with torch.inference_mode():
            mean = ev.model.actor(torch.from_numpy(ev.obs))
        step = ev.envs.step(mean.numpy())
        ev.obs, ev.t = step.obs, ev.t + 1
        ev.total += float(step.rewards[0])
        done = bool(step.terminated[0] or step.truncated[0])
        robot_id = _int_or_none(ev.meta.get("robot_id"))
        self._show(f"eval-{robot_id}", robot_id, ev.envs, float(step.rewards[0]),
                   bool(step.terminated[0]), bool(step.truncated[0]), ev.total)
        if not done:
            return
        fitness = ev.meta.get("fitness")
        report = {"schema": "codesign_ros/evaluation/1", "bridge": self.name,
                  "robot_id": robot_id, "generation": _int_or_none(ev.meta.get("generation")),
                  "task": ev.meta["task"], "method": ev.meta["method"], "body": ev.meta["body"],
                  "fitness": None if fitness is None else float(fitness),
                  "return": ev.total, "steps": ev.t, "seed": ev.seed}
        self.pub_eval.publish(String(data=encode_json("evaluation", report)))
        self.get_logger().info(f"evaluated robot {robot_id}: return {ev.total:.3f} "
                               f"in {ev.t} steps")
        ev.envs.close()
        self._next_eval()

    def close(self) -> None:
        for session in self.sessions.values():
            session.envs.close()
        self.sessions.clear()


def _int_or_none(value):
    try:
        return None if value is None else int(value)
    except ValueError:
        return None


def main(args=None):
    try:
        code = run_node(SimulatorBridge, args)
    except ValueError as exc:
        print(f"simulator_bridge: {exc}", flush=True)
        code = 2
    raise SystemExit(code)


if __name__ == "__main__":
    main()
