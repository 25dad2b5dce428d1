"""The simulator bridge's evaluation player: robots play one deterministic episode each.

Each plays a step at a time (the node's timer), shown live and recorded.

A robot's weights come with their header (robot id, generation, fitness, task, body, evaluation
seed, action mode); the episode is ``simulation.DeterministicEpisode``, the one training's
evaluations play, so with the robot's own seed it replays the return that earned its fitness.
Each finished episode yields an ``evaluation`` report (msg_schemas/evaluation.schema.json).
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from .. import weights
from ..envs import SIM_DT, action_to_sim
from ..morphology import Body
from ..simulation import DeterministicEpisode, EnvSpec, LocalEnvs
from .bridge_display import LiveDisplay
from .bridge_recordings import EvaluationRecordings, int_or_none
from .recording import RolloutRecorder


@dataclass
class Evaluation:
    model: object
    meta: dict
    envs: LocalEnvs
    episode: DeterministicEpisode
    recorder: RolloutRecorder | None = None


class EvaluationPlayer:
    """Robots waiting to be played (the ``max_waiting`` latest), and the one playing."""

    def __init__(self, bridge: str, eval_seed: int, display: LiveDisplay,
                 recordings: EvaluationRecordings | None, report: Callable[[dict], None],
                 log: Callable[[str, str], None], max_waiting: int = 8):
        self.bridge, self.eval_seed = bridge, int(eval_seed)
        self.display, self.recordings, self.report, self.log = display, recordings, report, log
        self.waiting: deque[tuple[bytes, dict]] = deque()
        self.max_waiting = int(max_waiting)
        self.current: Evaluation | None = None
        self.served_run: str | None = None   # the run id of the manager this bridge serves

    def add(self, blob: bytes, meta: dict) -> None:
        """Queue a robot (weights already checked); it starts at once if nothing plays.

        Beyond ``max_waiting`` robots the oldest waiting one is dropped, and the log says so.
        """
        self.waiting.append((blob, meta))
        if len(self.waiting) > self.max_waiting:
            _, old = self.waiting.popleft()
            self.log("warning", f"evaluation queue full ({self.max_waiting} waiting): dropped "
                                f"robot {old.get('robot_id')} of generation "
                                f"{old.get('generation')}")
        if self.current is None:
            self._next()

    def _next(self) -> None:
        self.current = None
        while self.waiting and self.current is None:
            blob, meta = self.waiting.popleft()
            try:
                model = weights.from_bytes(blob).eval()
                seed = self.eval_seed if self.eval_seed >= 0 else int(meta.get("eval_seed", 0))
                envs = LocalEnvs(EnvSpec(meta["task"], Body.from_key(meta["body"]), 1,
                                         model.obs_kind, meta.get("action_mode", "centered"),
                                         int(meta.get("episode_steps", 0)) or None))
                self.current = Evaluation(model, meta, envs,
                                          DeterministicEpisode(model, envs, seed))
            except (ValueError, KeyError, RuntimeError) as exc:
                self.log("error", f"cannot evaluate robot {meta.get('robot_id')}: {exc}")
        if self.current is not None and self.recordings is not None:
            ev = self.current
            ev.recorder = self.recordings.start(ev.meta, ev.episode.seed, ev.model.obs_kind,
                                                self.served_run)

    def step(self) -> bool:
        """Play one step of the current robot; return whether a robot is still playing."""
        ev = self.current
        if ev is None:
            return False
        episode = ev.episode
        mean, step = episode.step()
        robot_id = int_or_none(ev.meta.get("robot_id"))
        sim_time = episode.t * SIM_DT
        shown = self.display.show(f"eval-{robot_id}", robot_id, ev.envs,
                                  action_to_sim(mean[0], ev.envs.spec.action_mode),
                                  float(step.rewards[0]), bool(step.terminated[0]),
                                  bool(step.truncated[0]), episode.total, sim_time)
        if ev.recorder is not None:
            ev.recorder = self.recordings.write(ev.recorder, shown, sim_time, episode.t)
        if not episode.done:
            return True
        fitness = ev.meta.get("fitness")
        self.report({"schema": "codesign_ros/evaluation/1", "bridge": self.bridge,
                     "robot_id": robot_id, "generation": int_or_none(ev.meta.get("generation")),
                     "task": ev.meta["task"], "method": ev.meta["method"],
                     "body": ev.meta["body"], "fitness": None if fitness is None else
                     float(fitness), "return": episode.total, "steps": episode.t,
                     "seed": episode.seed})
        recorded = self._stop_recording(ev)
        self.log("info", f"evaluated robot {robot_id}: return {episode.total:.3f} in "
                         f"{episode.t} steps" + (f"; recorded to {recorded}" if recorded else ""))
        ev.envs.close()
        self._next()
        return self.current is not None

    def _stop_recording(self, ev: Evaluation):
        recorder, ev.recorder = ev.recorder, None
        return None if self.recordings is None else self.recordings.stop(recorder)

    def close(self) -> None:
        """Stop mid-evaluation: the recording is kept, complete and shorter."""
        ev, self.current = self.current, None
        if ev is None:
            return
        path = self._stop_recording(ev)
        if path is not None:
            self.log("warning", f"stopped during the evaluation of robot "
                                f"{ev.meta.get('robot_id')}: {path} holds its first "
                                f"{ev.episode.t} steps")
        ev.envs.close()
