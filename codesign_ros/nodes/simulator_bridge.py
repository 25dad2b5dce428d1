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
"""
from __future__ import annotations

import contextlib
import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from rclpy.node import Node
from rclpy.serialization import serialize_message
from std_msgs.msg import Float32MultiArray, String, UInt8MultiArray
from visualization_msgs.msg import MarkerArray

from .. import weights
from ..envs import EDGE_SCALE, SIM_DT, action_to_sim
from ..morphology import body_from_hash
from ..simulation import DeterministicEpisode, EnvSpec, LocalEnvs
from ..wire import (
    DEFAULT_MAX_BLOB,
    WireError,
    check_blob,
    decode_tensors,
    encode_json,
    encode_tensors,
)
from .common import (
    BEST_ROBOT,
    EVALUATIONS,
    LATCHED,
    LATEST,
    RELIABLE,
    declare,
    node_main,
    sim_topic,
)
from .recording import RecordingError, RolloutRecorder
from .views import SceneMarkers, matrix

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
                       "the run folder's recordings/ when this machine has the run folder "
                       "(the robot's header names it), else ./recordings"),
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
    episode: DeterministicEpisode
    seed: int
    recorder: RolloutRecorder | None = None

    @property
    def t(self) -> int:
        return self.episode.t

    @property
    def total(self) -> float:
        return self.episode.total


class SimulatorBridge(Node):
    def __init__(self):
        super().__init__("simulator_bridge")
        p = declare(self, PARAMETERS)
        self.finished, self.exit_code = False, 0
        torch.set_num_threads(1)  # one robot's forward pass: threads only add overhead
        self.name = p["bridge_name"]
        self.max_sessions = int(p["max_sessions"])
        self.session_timeout = float(p["session_timeout_s"])
        self.publish_period = float(p["publish_period_s"])
        self.eval_seed = int(p["eval_seed"])
        self.max_blob = int(p["max_blob_bytes"])
        self.record = bool(p["record"])
        self.record_dir = Path(p["record_dir"]) if str(p["record_dir"]).strip() else None
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ValueError(f"bridge_name must be letters, digits and _, got {self.name!r}")
        self.sessions: dict[str, Session] = {}
        self.evals: deque[tuple[bytes, dict]] = deque(maxlen=8)
        self.current: Evaluation | None = None
        self.markers = SceneMarkers()
        self.last_shown = 0.0
        topic = lambda leaf: sim_topic(self.name, leaf)  # noqa: E731
        self.pub_reply = self.create_publisher(UInt8MultiArray, topic("replies"), RELIABLE)
        shown_types = {"markers": MarkerArray, "points": Float32MultiArray,
                       "node_features": Float32MultiArray, "edges": Float32MultiArray,
                       "actions": Float32MultiArray, "step": String}
        self.topics = {leaf: topic(leaf) for leaf in shown_types}
        self.pubs = {leaf: self.create_publisher(cls, topic(leaf), 10)
                     for leaf, cls in shown_types.items()}
        self.pub_eval = self.create_publisher(String, EVALUATIONS, LATCHED)
        self.create_subscription(UInt8MultiArray, topic("requests"), self.on_request, RELIABLE)
        self.create_subscription(UInt8MultiArray, topic("evaluate"), self.on_evaluate, RELIABLE)
        if p["evaluate_best"]:
            self.create_subscription(UInt8MultiArray, BEST_ROBOT, self.on_evaluate, LATEST)
        self.create_timer(5.0, self.on_expire)
        self.eval_timer = self.create_timer(0.001, self.on_eval_step)
        self.eval_timer.cancel()
        self.get_logger().info(
            f"simulator bridge {self.name} ready on {topic('requests')}; evaluations "
            + ("not recorded" if not self.record else "recorded to " + (
                str(self.record_dir.resolve()) if self.record_dir is not None else
                "the run folder's recordings/ (or ./recordings)")))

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
        if op == "evaluate":
            if "seed" not in req:
                raise ValueError("an evaluate request needs a seed")
            total, steps = envs.evaluate(_model(tensors, envs), int(req["seed"]))
            return {"return": total, "steps": steps}, {}
        if envs.flats[0] is None:
            raise ValueError(f"{op} before reset")

        def shown(step, actions):
            session.returns += step.rewards
            self._show_training(sid, session, step, actions[0])
            session.returns[step.terminated | step.truncated] = 0.0

        if op == "rollout":
            obs, state = tensors.get("obs"), tensors.get("gen_state")
            if obs is None or state is None or "steps" not in req:
                raise ValueError("a rollout request needs tensors 'obs' and 'gen_state' and "
                                 "a number of steps")
            gen = torch.Generator()
            gen.set_state(torch.from_numpy(state.astype(np.uint8)))
            ro = envs.rollout(_model(tensors, envs), obs.astype(np.float32), gen,
                              int(req["steps"]), on_step=shown)
            return {}, {"obs": ro.obs, "actions": ro.actions.numpy(), "logp": ro.logp.numpy(),
                        "rewards": ro.rewards, "terminated": ro.terminated.astype(np.uint8),
                        "truncated": ro.truncated.astype(np.uint8), "final_obs": ro.final_obs,
                        "next_obs": ro.next_obs, "gen_state": gen.get_state().numpy()}
        actions = tensors.get("actions")
        if actions is None or actions.dtype != np.float32:
            raise ValueError("a step request needs a float32 tensor 'actions'")
        step = envs.step(actions)
        shown(step, actions)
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
    def _show_training(self, sid: str, session: Session, step, u: np.ndarray) -> None:
        if self.publish_period <= 0 or self.current is not None:
            return
        now = time.monotonic()
        if now - self.last_shown < self.publish_period:
            return
        self.last_shown = now
        envs = session.envs
        self._show(sid, session.robot_id, envs, action_to_sim(u, envs.spec.action_mode),
                   float(step.rewards[0]), bool(step.terminated[0]), bool(step.truncated[0]),
                   float(session.returns[0]), self.get_clock().now().nanoseconds * 1e-9)

    def _show(self, sid, robot_id, envs: LocalEnvs, actions: np.ndarray, reward, terminated,
              truncated, ret, stamp_s: float) -> dict:
        """Publish the first env's state; return {leaf: (type, CDR bytes)} it published."""
        env = envs.envs[0]
        feats = env.graph_obs(envs.flats[0])
        src, dst = env.graph.edge_index
        d = env.graph.edge_features(feats[:, :2]) * EDGE_SCALE
        edges = np.stack([src, dst, d[:, 0], d[:, 1]], axis=1)
        shown = {
            "markers": self.markers(env.scene(), stamp_s),
            "points": matrix(env.point_positions(), ("node", "xy")),
            "node_features": matrix(feats, ("node", "feature")),
            "edges": matrix(edges, ("edge", "src_dst_dx_dy")),
            "actions": matrix(actions, ("actuator",)),
            "step": String(data=encode_json("sim_step", {
                "schema": "codesign_ros/sim_step/1", "bridge": self.name, "session": sid,
                "robot_id": robot_id, "t": env._t, "reward": reward, "terminated": terminated,
                "truncated": truncated, "episode_return": ret})),
        }
        # serialized once: the same bytes go to the subscribers and into a recording
        shown = {leaf: (type(msg), serialize_message(msg)) for leaf, msg in shown.items()}
        for leaf, (_, data) in shown.items():
            self.pubs[leaf].publish(data)
        return shown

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
                self.current = Evaluation(model.eval(), meta, envs,
                                          DeterministicEpisode(model, envs, seed), seed)
            except (ValueError, KeyError, RuntimeError) as exc:
                self.get_logger().error(f"cannot evaluate robot {meta.get('robot_id')}: {exc}")
        if self.current is not None and self.record:
            self.current.recorder = self._start_recording(self.current)
        if self.current is not None:
            self.eval_timer.reset()
        else:
            self.eval_timer.cancel()

    def on_eval_step(self) -> None:
        ev = self.current
        if ev is None:
            self.eval_timer.cancel()
            return
        mean, step = ev.episode.step()
        done = ev.episode.done
        robot_id = _int_or_none(ev.meta.get("robot_id"))
        sim_time = ev.t * SIM_DT
        shown = self._show(f"eval-{robot_id}", robot_id, ev.envs,
                           action_to_sim(mean[0], ev.envs.spec.action_mode),
                           float(step.rewards[0]), bool(step.terminated[0]),
                           bool(step.truncated[0]), ev.total, sim_time)
        if ev.recorder is not None:
            self._record_step(ev, shown, sim_time)
        if not done:
            return
        fitness = ev.meta.get("fitness")
        report = {"schema": "codesign_ros/evaluation/1", "bridge": self.name,
                  "robot_id": robot_id, "generation": _int_or_none(ev.meta.get("generation")),
                  "task": ev.meta["task"], "method": ev.meta["method"], "body": ev.meta["body"],
                  "fitness": None if fitness is None else float(fitness),
                  "return": ev.total, "steps": ev.t, "seed": ev.seed}
        self.pub_eval.publish(String(data=encode_json("evaluation", report)))
        recorded = self._stop_recording(ev)
        self.get_logger().info(f"evaluated robot {robot_id}: return {ev.total:.3f} "
                               f"in {ev.t} steps" + (f"; recorded to {recorded}" if recorded
                                                     else ""))
        ev.envs.close()
        self._next_eval()

    # ---- recording ---------------------------------------------------------------------------
    def _start_recording(self, ev: Evaluation) -> RolloutRecorder | None:
        """Open a recorder on a fresh file for ``ev``; None (an error logged) if none can be.

        A failed recording never stops an evaluation.
        """
        m = ev.meta
        robot_id, generation = _int_or_none(m.get("robot_id")), _int_or_none(m.get("generation"))
        stem = ("" if generation is None else f"gen{generation:04d}-") + \
            ("robot-unknown" if robot_id is None else f"robot{robot_id:04d}")
        metadata = {k: str(m.get(k, "")) for k in ("task", "method", "robot_id", "parent",
                                                    "body", "generation", "fitness", "run_seed",
                                                    "eval_seed", "action_mode")}
        metadata.update(seed=str(ev.seed), bridge=self.name, obs_kind=ev.model.obs_kind,
                        sim_dt_s=repr(SIM_DT))
        path, folder = None, self._record_folder(m)
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = _claim(folder, stem)
            return RolloutRecorder(path, metadata)
        except (OSError, RecordingError) as exc:
            if path is not None:  # no empty or headless file left behind (a full disk)
                with contextlib.suppress(OSError):
                    path.unlink()
            self.get_logger().error(f"cannot record robot {robot_id} in {folder}: "
                                    f"{exc}; evaluating it without a recording")
            return None

    def _record_folder(self, meta: dict) -> Path:
        if self.record_dir is not None:
            return self.record_dir
        run_dir = Path(meta.get("run_dir") or "recordings-nowhere")
        if meta.get("run_dir") and (run_dir / "config.json").is_file():
            return run_dir / "recordings"  # the manager's run folder, on this machine
        return Path("recordings")

    def _record_step(self, ev: Evaluation, shown: dict, sim_time: float) -> None:
        try:
            for leaf, (cls, data) in shown.items():
                ev.recorder.write_serialized(self.topics[leaf], cls, data, sim_time)
        except (OSError, RecordingError, ValueError, TypeError) as exc:
            self.get_logger().error(f"recording {ev.recorder.path} failed at step {ev.t}: "
                                    f"{exc}; the evaluation goes on unrecorded")
            with contextlib.suppress(Exception):
                ev.recorder.close()
            ev.recorder = None

    def _stop_recording(self, ev: Evaluation) -> Path | None:
        rec, ev.recorder = ev.recorder, None
        if rec is None:
            return None
        try:
            rec.close()
        except (OSError, RecordingError) as exc:
            self.get_logger().error(f"cannot finish the recording {rec.path}: {exc}")
            return None
        return rec.path

    def close(self) -> None:
        if self.current is not None:  # stopped mid-evaluation: keep a complete, shorter file
            path = self._stop_recording(self.current)
            if path is not None:
                self.get_logger().warning(f"stopped during the evaluation of robot "
                                          f"{self.current.meta.get('robot_id')}: {path} holds "
                                          f"its first {self.current.t} steps")
            self.current.envs.close()
            self.current = None
        for session in self.sessions.values():
            session.envs.close()
        self.sessions.clear()


def _claim(folder: Path, stem: str) -> Path:
    """Create a new file folder/stem.mcap, or stem-2.mcap, ... if taken.

    A name is taken when a robot is evaluated again, or another bridge writes to the same
    folder; the file is created exclusively, so no two writers share one.
    """
    for n in range(1, 10_000):
        path = folder / (f"{stem}.mcap" if n == 1 else f"{stem}-{n}.mcap")
        try:
            os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        except FileExistsError:
            continue
        return path
    raise OSError(f"{folder}: {stem}.mcap and 9998 numbered variants all exist")


def _model(tensors: dict, envs: LocalEnvs):
    """Return the policy a rollout or evaluate request carries, checked against the session."""
    blob = tensors.get("model")
    if blob is None:
        raise ValueError("the request carries no tensor 'model'")
    try:
        model = weights.from_bytes(blob.astype(np.uint8).tobytes())
    except weights.WeightsError as exc:
        raise ValueError(f"bad model: {exc}") from exc
    if not np.array_equal(model.body, envs.envs[0].body) or model.task != envs.spec.task:
        raise ValueError("the model is for another robot or task than this session")
    if model.obs_kind != envs.spec.obs_kind:
        raise ValueError(f"the model reads {model.obs_kind} observations, the session "
                         f"gives {envs.spec.obs_kind}")
    return model


def _int_or_none(value):
    try:
        return None if value is None else int(value)
    except ValueError:
        return None


def main(args=None):
    node_main(SimulatorBridge, "simulator_bridge", (ValueError,), args)


if __name__ == "__main__":
    main()
