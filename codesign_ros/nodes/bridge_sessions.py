"""The simulator bridge's session server: batches of EvoGym environments for remote trainers.

A remote trainer (``sim_client.RemoteEnvs``) opens a session (a batch of environments of one
robot), resets it, plays rollouts or single batched steps in it, evaluates in it and closes it,
one ``sim_request`` message per operation. The answer to every request is kept, so a trainer
that missed an answer asks again with the same seq and gets the same reply; an older seq is a
stale retransmission and gets none. No ROS here: the node hands messages in and sends what
comes out.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from .. import weights
from ..simulation import EnvSpec, LocalEnvs, Step
from ..wire import WireError, decode_tensors, encode_tensors

REPLY_SCHEMA = "codesign_ros/sim_reply/1"


@dataclass
class Session:
    envs: LocalEnvs
    robot_id: int | None
    seq: int = -1
    reply: bytes = b""
    used: float = field(default_factory=time.monotonic)
    returns: np.ndarray | None = None  # each env's return in its current episode


class SessionServer:
    """Serve sim_request messages; ``on_step(sid, session, step, actions)`` sees every step."""

    def __init__(self, max_sessions: int, max_bytes: int, log: Callable[[str, str], None],
                 on_step: Callable[[str, Session, Step, np.ndarray], None]):
        self.sessions: dict[str, Session] = {}
        self.max_sessions, self.max_bytes = int(max_sessions), int(max_bytes)
        self.log, self.on_step = log, on_step  # log(level, text), level "info" | "warning" ...

    def handle(self, blob: bytes) -> bytes | None:
        """Return the reply to send for one request message, or None (send nothing)."""
        try:
            req, tensors = decode_tensors("sim_request", blob, self.max_bytes)
        except WireError as exc:
            self.log("error", f"dropped a request: {exc}")
            return None
        sid, seq = req["session"], req["seq"]
        session = self.sessions.get(sid)
        if session is not None and seq == session.seq:
            return session.reply  # the trainer missed our answer: the same again
        if session is not None and seq < session.seq:
            return None  # a stale retransmission
        try:
            header, out = self._serve(req, tensors)
            reply = encode_tensors("sim_reply", {"schema": REPLY_SCHEMA, "session": sid,
                                                 "seq": seq, "ok": True, "error": None,
                                                 **header}, out)
        except (ValueError, KeyError, RuntimeError) as exc:
            self.log("error", f"session {sid} {req['op']} #{seq} failed: {exc}")
            reply = encode_tensors("sim_reply", {"schema": REPLY_SCHEMA, "session": sid,
                                                 "seq": seq, "ok": False, "error": str(exc)}, {})
        session = self.sessions.get(sid)
        if session is not None:
            session.seq, session.reply, session.used = seq, reply, time.monotonic()
        return reply

    def _serve(self, req: dict, tensors: dict) -> tuple[dict, dict]:
        sid, op = req["session"], req["op"]
        if op == "open":
            return self._open(sid, req)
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
            total, steps = envs.evaluate(request_model(tensors, envs), int(req["seed"]))
            return {"return": total, "steps": steps}, {}
        if envs.flats[0] is None:
            raise ValueError(f"{op} before reset")

        def seen(step, actions):
            session.returns += step.rewards
            self.on_step(sid, session, step, actions)
            session.returns[step.terminated | step.truncated] = 0.0

        if op == "rollout":
            obs, state = tensors.get("obs"), tensors.get("gen_state")
            if obs is None or state is None or "steps" not in req:
                raise ValueError("a rollout request needs tensors 'obs' and 'gen_state' and "
                                 "a number of steps")
            gen = torch.Generator()
            gen.set_state(torch.from_numpy(state.astype(np.uint8)))
            ro = envs.rollout(request_model(tensors, envs), obs.astype(np.float32), gen,
                              int(req["steps"]), on_step=seen)
            return {}, {"obs": ro.obs, "actions": ro.actions.numpy(), "logp": ro.logp.numpy(),
                        "rewards": ro.rewards, "terminated": ro.terminated.astype(np.uint8),
                        "truncated": ro.truncated.astype(np.uint8), "final_obs": ro.final_obs,
                        "next_obs": ro.next_obs, "gen_state": gen.get_state().numpy()}
        actions = tensors.get("actions")
        if actions is None or actions.dtype != np.float32:
            raise ValueError("a step request needs a float32 tensor 'actions'")
        step = envs.step(actions)
        seen(step, actions)
        return {}, {"obs": step.obs, "rewards": step.rewards,
                    "terminated": step.terminated.astype(np.uint8),
                    "truncated": step.truncated.astype(np.uint8), "final_obs": step.final_obs}

    def _open(self, sid: str, req: dict) -> tuple[dict, dict]:
        if "spec" not in req:
            raise ValueError("an open request needs a spec")
        if sid in self.sessions:
            self.sessions.pop(sid).envs.close()
        while len(self.sessions) >= self.max_sessions:
            oldest = min(self.sessions, key=lambda k: self.sessions[k].used)
            self.log("warning", f"closing session {oldest}: too many sessions")
            self.sessions.pop(oldest).envs.close()
        envs = LocalEnvs(EnvSpec(**req["spec"]))
        self.sessions[sid] = Session(envs, req.get("robot_id"))
        self.log("info", f"session {sid}: {envs.num_envs} x {req['spec']['task']} "
                         f"for robot {req.get('robot_id')}")
        return {"num_actuators": envs.envs[0].num_actuators}, {}

    def expire(self, timeout_s: float) -> None:
        """Close the sessions idle for longer than ``timeout_s`` (their trainers are gone)."""
        now = time.monotonic()
        for sid in [k for k, s in self.sessions.items() if now - s.used > timeout_s]:
            self.log("warning", f"closing idle session {sid}")
            self.sessions.pop(sid).envs.close()

    def close(self) -> None:
        for session in self.sessions.values():
            session.envs.close()
        self.sessions.clear()


def request_model(tensors: dict, envs: LocalEnvs):
    """Return the policy a rollout or evaluate request carries, checked against the session."""
    blob = tensors.get("model")
    if blob is None:
        raise ValueError("the request carries no tensor 'model'")
    try:
        model = weights.from_bytes(blob.astype(np.uint8).tobytes())
    except weights.WeightsError as exc:
        raise ValueError(f"bad model: {exc}") from exc
    if model.body != envs.spec.body or model.task != envs.spec.task:
        raise ValueError("the model is for another robot or task than this session")
    if model.obs_kind != envs.spec.obs_kind:
        raise ValueError(f"the model reads {model.obs_kind} observations, the session "
                         f"gives {envs.spec.obs_kind}")
    return model
