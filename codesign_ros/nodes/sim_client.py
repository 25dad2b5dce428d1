"""A trainer's side of the simulator bridge: environment batches that live in another process.

``BridgeClient`` owns a small node of its own, spun only by the thread that trains, so a step's
answer is picked up the moment it arrives (no hand-off between threads). ``RemoteEnvs`` has the
interface of ``simulation.LocalEnvs``; PPO cannot tell them apart, and the results are the same
bit for bit.
"""
from __future__ import annotations

import itertools
import time
import uuid
from collections.abc import Callable

import numpy as np
import torch
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import UInt8MultiArray

from .. import weights
from ..simulation import EnvSpec, Rollout, Step, TrainingCancelled
from ..wire import DEFAULT_MAX_BLOB, WireError, decode_tensors, encode_tensors
from .common import RELIABLE, sim_topic

RESEND_S = 2.0  # ask again (same seq) when an answer is this late


class BridgeError(RuntimeError):
    """The bridge did not answer, or answered with an error."""


class BridgeClient:
    def __init__(self, context_node_name: str, bridges: list[str], timeout_s: float = 30.0,
                 max_bytes: int = DEFAULT_MAX_BLOB,
                 should_stop: Callable[[], bool] | None = None, namespace: str = ""):
        if not bridges:
            raise ValueError("a BridgeClient needs at least one bridge name")
        # its own name even where the process's command line renames its node (`-r __node:=`,
        # as `ros2 launch` does): two nodes of one name in a process clash on /rosout. Without
        # the global arguments it must be told the namespace (the worker's)
        self.node = Node(context_node_name, namespace=namespace, use_global_arguments=False)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.timeout, self.max_bytes = float(timeout_s), int(max_bytes)
        self.should_stop = should_stop or (lambda: False)
        self.pubs = {b: self.node.create_publisher(UInt8MultiArray, sim_topic(b, "requests"),
                                                   RELIABLE) for b in bridges}
        for b in bridges:
            self.node.create_subscription(UInt8MultiArray, sim_topic(b, "replies"),
                                          self._on_reply, RELIABLE)
        self.replies: dict[tuple[str, int], tuple[dict, dict]] = {}
        self.matched: set[str] = set()  # bridges whose topics were seen matched once
        self.waiting: set[str] = set()
        self._next_bridge = itertools.cycle(bridges)

    def _on_reply(self, msg: UInt8MultiArray) -> None:
        try:
            header, tensors = decode_tensors("sim_reply", bytes(msg.data), self.max_bytes)
        except WireError as exc:
            self.node.get_logger().error(f"dropped a bridge reply: {exc}")
            return
        if header["session"] in self.waiting:  # other trainers' answers share the topic
            self.replies[(header["session"], header["seq"])] = (header, tensors)

    def pick(self) -> str:
        return next(self._next_bridge)

    def call(self, bridge: str, header: dict, tensors: dict) -> tuple[dict, dict]:
        """Send one request and wait for its answer, asking again while it is late."""
        pub = self.pubs[bridge]
        key = (header["session"], header["seq"])
        blob = encode_tensors("sim_request", {"schema": "codesign_ros/sim_request/1", **header},
                              tensors)
        msg = UInt8MultiArray()
        msg.data = blob
        start = sent = time.monotonic()
        while bridge not in self.matched:
            if pub.get_subscription_count() and \
                    self.node.count_publishers(sim_topic(bridge, "replies")):
                self.matched.add(bridge)
                break
            if time.monotonic() - start > self.timeout:
                raise BridgeError(f"no simulator bridge {bridge!r} on "
                                  f"{sim_topic(bridge, 'requests')} after {self.timeout:.0f} s")
            self._spin(0.05)
        self.waiting.add(header["session"])
        pub.publish(msg)
        while key not in self.replies:
            now = time.monotonic()
            if now - start > self.timeout:
                raise BridgeError(f"bridge {bridge!r} did not answer {header['op']} "
                                  f"#{header['seq']} within {self.timeout:.0f} s")
            if now - sent > RESEND_S:
                pub.publish(msg)
                sent = now
            self._spin(0.5)
        reply, out = self.replies.pop(key)
        if not reply["ok"]:
            raise BridgeError(f"bridge {bridge!r}: {reply.get('error')}")
        return reply, out

    def _spin(self, timeout: float) -> None:
        if self.should_stop():
            raise TrainingCancelled("stopped while waiting for the simulator bridge")
        self.executor.spin_once(timeout_sec=timeout)

    def done_with(self, session: str) -> None:
        self.waiting.discard(session)
        for key in [k for k in self.replies if k[0] == session]:
            del self.replies[key]

    def destroy(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


class RemoteEnvs:
    """``spec.num_envs`` environments in a simulator bridge (one session of it)."""

    def __init__(self, client: BridgeClient, spec: EnvSpec, robot_id: int | None = None,
                 bridge: str | None = None):
        self.client, self.spec = client, spec
        self.bridge = bridge or client.pick()
        self.session = uuid.uuid4().hex
        self.seq = 0
        self.num_envs = spec.num_envs
        reply, _ = self._call("open", {"spec": spec.to_json(), "robot_id": robot_id}, {})
        self.num_actuators = reply["num_actuators"]

    def _call(self, op: str, extra: dict, tensors: dict):
        self.seq += 1
        return self.client.call(self.bridge, {"op": op, "session": self.session,
                                              "seq": self.seq, **extra}, tensors)

    def reset(self, seeds=None) -> np.ndarray:
        tensors = {} if seeds is None else {"seeds": np.asarray(seeds, dtype=np.int64)}
        _, out = self._call("reset", {}, tensors)
        return out["obs"]

    def step(self, actions: np.ndarray) -> Step:
        _, out = self._call("step", {}, {"actions": np.asarray(actions, dtype=np.float32)})
        try:
            return Step(out["obs"], out["rewards"], out["terminated"].astype(bool),
                        out["truncated"].astype(bool), out["final_obs"])
        except KeyError as exc:
            raise BridgeError(f"bridge {self.bridge!r} sent a step reply without {exc}") from exc

    def rollout(self, model, obs: np.ndarray, gen: torch.Generator, steps: int,
                should_stop=None) -> Rollout:
        """Run the whole rollout in the bridge.

        The policy goes there once, the trajectory comes back once (``should_stop`` is the
        client's, polled while it waits).
        """
        _, out = self._call("rollout", {"steps": int(steps)}, {
            "model": np.frombuffer(weights.to_bytes(model), dtype=np.uint8),
            "gen_state": gen.get_state().numpy(), "obs": np.asarray(obs, dtype=np.float32)})
        try:
            gen.set_state(torch.from_numpy(out["gen_state"].copy()))
            return Rollout(out["obs"], torch.from_numpy(out["actions"]),
                           torch.from_numpy(out["logp"]), out["rewards"],
                           out["terminated"].astype(bool), out["truncated"].astype(bool),
                           out["final_obs"], out["next_obs"])
        except (KeyError, RuntimeError) as exc:
            raise BridgeError(f"bridge {self.bridge!r} sent a bad rollout reply: {exc}") from exc

    def evaluate(self, model, seed: int) -> tuple[float, int]:
        reply, _ = self._call("evaluate", {"seed": int(seed)},
                              {"model": np.frombuffer(weights.to_bytes(model), dtype=np.uint8)})
        if "return" not in reply or "steps" not in reply:
            raise BridgeError(f"bridge {self.bridge!r} sent an evaluate reply without a return")
        return float(reply["return"]), int(reply["steps"])

    def close(self) -> None:
        try:
            self.seq += 1
            msg = UInt8MultiArray()
            msg.data = encode_tensors("sim_request", {
                "schema": "codesign_ros/sim_request/1", "op": "close", "session": self.session,
                "seq": self.seq}, {})
            self.client.pubs[self.bridge].publish(msg)  # no need to wait for the answer
        finally:
            self.client.done_with(self.session)
