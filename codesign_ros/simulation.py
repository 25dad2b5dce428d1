"""A batch of environments for one robot: the simulator as PPO sees it, here or behind ROS.

PPO steps ``num_envs`` copies of one robot together: ``step(actions)`` takes one action row per
environment and gives back every environment's next observation, reward and episode end. An
environment whose episode ends is reset at once (auto-reset) with the seed
``derive_seed(reset_seed, SEED_RESET, k, episode)``, so the stream of episodes depends on the
seed alone, wherever the simulator runs. ``rollout`` plays a whole PPO rollout with the
stochastic policy and ``evaluate`` one episode of the deterministic one (DeterministicEpisode);
they exist so that a remote simulator gets one message per rollout instead of one per step.
``LocalEnvs`` runs EvoGym in this process; the simulator bridge node serves the same batch to a
remote trainer (``nodes/sim_client.RemoteEnvs``) and both give bit-identical results.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from .envs import RobotEnv
from .morphology import Body, as_body

OBS_KINDS = ("flat", "graph")


class TrainingCancelled(Exception):
    """Raised inside training when its ``should_stop`` says so (a worker shutting down)."""


SEED_RESET = 4  # derive_seed(reset_seed, SEED_RESET, env, episode): the auto-reset episodes


def derive_seed(*parts: int) -> int:
    """Return a 32-bit seed that depends on ``parts`` alone (numpy SeedSequence)."""
    return int(np.random.SeedSequence([int(p) & 0xFFFFFFFF for p in parts]).generate_state(1)[0])


@dataclass
class Step:
    obs: np.ndarray          # [b, ...] float32, after auto-reset where an episode ended
    rewards: np.ndarray      # [b] float64, the task's raw rewards
    terminated: np.ndarray   # [b] bool
    truncated: np.ndarray    # [b] bool (time limit)
    final_obs: np.ndarray    # [number truncated, ...] the observation at each truncation, env order


@dataclass
class Rollout:
    """``steps`` batched steps of the stochastic policy (t-major, env-minor)."""

    obs: np.ndarray          # [n, b, ...] float32, the observation each action was chosen from
    actions: torch.Tensor    # [n, b, A] the sampled policy outputs
    logp: torch.Tensor       # [n, b] their log-probabilities
    rewards: np.ndarray      # [n, b] float64 raw task rewards
    terminated: np.ndarray   # [n, b] bool
    truncated: np.ndarray    # [n, b] bool
    final_obs: np.ndarray    # [number truncated, ...] in (t, env) order
    next_obs: np.ndarray     # [b, ...] the observation after the last step


@dataclass(frozen=True)
class EnvSpec:
    """Everything that defines a batch; what a remote trainer sends to open one."""

    task: str
    body: Body                       # a Body, or anything Body() takes (checked here)
    num_envs: int
    obs_kind: str = "flat"
    action_mode: str = "centered"
    max_steps: int | None = None     # episode length; None: the task's own
    reset_seed: int | None = None    # auto-reset seeds derive from it; None: no auto-reset
    task_layer: str = "exact"        # envs.TASK_LAYERS: who computes obs and reward (same bits)

    def __post_init__(self):
        object.__setattr__(self, "body", as_body(self.body))
        if self.obs_kind not in OBS_KINDS:
            raise ValueError(f"obs_kind must be one of {OBS_KINDS}, got {self.obs_kind!r}")
        if int(self.num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {self.num_envs}")

    def to_json(self) -> dict:
        """Return the spec as the bridge's ``open`` request carries it (its body as rows)."""
        return {**{f.name: getattr(self, f.name) for f in fields(self)},
                "body": self.body.tolist()}


class LocalEnvs:
    """``spec.num_envs`` EvoGym environments in this process."""

    def __init__(self, spec: EnvSpec):
        self.spec = spec
        self.envs = [RobotEnv(spec.task, spec.body, spec.action_mode, spec.max_steps,
                              spec.task_layer) for _ in range(spec.num_envs)]
        self.episodes = [0] * spec.num_envs
        self.flats: list[np.ndarray | None] = [None] * spec.num_envs  # last raw observations

    @property
    def num_envs(self) -> int:
        return len(self.envs)

    def _observe(self, env: RobotEnv, flat: np.ndarray) -> np.ndarray:
        return env.graph_obs(flat) if self.spec.obs_kind == "graph" else flat

    def reset(self, seeds: Sequence[int] | None = None) -> np.ndarray:
        """Start an episode in every env: with ``seeds``, or the auto-reset rule's episode 0."""
        if seeds is None:
            if self.spec.reset_seed is None:
                raise ValueError("reset() needs seeds when the batch has no reset_seed")
            seeds = [derive_seed(self.spec.reset_seed, SEED_RESET, k, 0)
                     for k in range(self.num_envs)]
        if len(seeds) != self.num_envs:
            raise ValueError(f"{len(seeds)} seeds for {self.num_envs} environments")
        self.episodes = [0] * self.num_envs
        self.flats = [env.reset(int(s)) for env, s in zip(self.envs, seeds)]
        return np.stack([self._observe(env, f) for env, f in zip(self.envs, self.flats)])

    def step(self, actions: np.ndarray) -> Step:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, self.envs[0].num_actuators):
            raise ValueError(f"actions of shape {actions.shape}, expected "
                             f"{(self.num_envs, self.envs[0].num_actuators)}")
        b = self.num_envs
        rewards = np.zeros(b)
        terminated, truncated = np.zeros(b, dtype=bool), np.zeros(b, dtype=bool)
        obs, final = [], []
        for k, env in enumerate(self.envs):
            flat, rewards[k], terminated[k], truncated[k] = env.step(actions[k])
            if (terminated[k] or truncated[k]) and self.spec.reset_seed is not None:
                if truncated[k]:
                    final.append(self._observe(env, flat))
                self.episodes[k] += 1
                flat = env.reset(derive_seed(self.spec.reset_seed, SEED_RESET, k, self.episodes[k]))
            self.flats[k] = flat
            obs.append(self._observe(env, flat))
        obs = np.stack(obs)
        final = np.stack(final) if final else np.zeros((0,) + obs.shape[1:], dtype=obs.dtype)
        return Step(obs, rewards, terminated, truncated, final)

    def rollout(self, model, obs: np.ndarray, gen: torch.Generator, steps: int,
                should_stop: Callable[[], bool] | None = None,
                on_step: Callable[[Step, np.ndarray], None] | None = None) -> Rollout:
        """Play ``steps`` batched steps from ``obs`` with actions from ``model``'s policy.

        The actions are sampled by ``gen``; the policy stays fixed during the rollout.
        ``on_step(step, actions)`` sees every step (a bridge shows them).
        """
        b, a = self.num_envs, self.envs[0].num_actuators
        obs_buf = np.zeros((steps,) + obs.shape, dtype=np.float32)
        mean_buf, act_buf = torch.zeros((steps, b, a)), torch.zeros((steps, b, a))
        rewards = np.zeros((steps, b))
        terminated = np.zeros((steps, b), dtype=bool)
        truncated = np.zeros((steps, b), dtype=bool)
        finals = []
        with model.held():  # the policy is fixed during the rollout
            for t in range(steps):
                if should_stop is not None and should_stop():
                    raise TrainingCancelled(f"stopped at rollout step {t}")
                with torch.inference_mode():
                    mean = model.actor(torch.from_numpy(obs))
                    action = model.sample(mean, gen)
                obs_buf[t], mean_buf[t], act_buf[t] = obs, mean, action
                step = self.step(action.numpy())
                rewards[t], terminated[t], truncated[t] = (step.rewards, step.terminated,
                                                           step.truncated)
                finals.extend(step.final_obs)
                obs = step.obs
                if on_step is not None:
                    on_step(step, action.numpy())
            # once, not per step: elementwise and a sum per row, the same bits
            logp = model.log_prob(mean_buf, act_buf)
        final = np.stack(finals) if finals else np.zeros((0,) + obs.shape[1:], dtype=np.float32)
        return Rollout(obs_buf, act_buf, logp, rewards, terminated, truncated, final, obs)

    def evaluate(self, model, seed: int) -> tuple[float, int]:
        """Return (return, steps) of one full-length episode of the deterministic policy."""
        return DeterministicEpisode(model, self, seed).run()

    def close(self) -> None:
        for env in self.envs:
            env.close()


class DeterministicEpisode:
    """One episode of a model's deterministic policy (the Gaussian mean), step by step.

    It plays in ``envs``, a batch of one environment without auto-reset, reset with ``seed``;
    the return is of the raw task reward. Training's evaluations (``run``), the simulator
    bridge's evaluation player (a step per timer tick) and the Rerun rollout view (drawing the
    state before each step) all play episodes through it.
    """

    def __init__(self, model, envs, seed: int):
        if envs.spec.reset_seed is not None or envs.num_envs != 1:
            raise ValueError("an evaluation needs a batch of one environment without auto-reset")
        self.model, self.envs, self.seed = model, envs, int(seed)
        self.obs = envs.reset([self.seed])   # [1, ...] what the next action is chosen from
        self.t, self.total, self.done = 0, 0.0, False

    def step(self) -> tuple[np.ndarray, Step]:
        """Take one step; return the action (the policy mean, [1, A]) and the step."""
        if self.done:
            raise RuntimeError("the episode has ended")
        with torch.inference_mode():
            mean = self.model.actor(torch.from_numpy(self.obs)).numpy()
        step = self.envs.step(mean)
        self.t += 1
        self.total += float(step.rewards[0])
        self.done = bool(step.terminated[0] or step.truncated[0])
        self.obs = step.obs
        return mean, step

    def run(self) -> tuple[float, int]:
        """Play the rest of the episode; return (return, steps)."""
        while not self.done:
            self.step()
        return self.total, self.t
