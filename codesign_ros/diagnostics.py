"""How much a policy's action follows its body's state: a gait or a posture.

PPO can leave a controller whose action mean is almost constant in time: one fixed posture per
actuator, which walks a little with the exploration noise and stands without it. Over one
episode of the deterministic policy (the Gaussian mean, what fitness measures), with u[t, a] the
action mean of actuator a at step t:

    action_std_time  = mean_a std_t u[t, a]          how far each actuator's command moves
    action_abs       = mean_{t,a} |u[t, a]|           how large the commands are
    action_spread    = std_a mean_t u[t, a]           how different the actuators' postures are

and the same split for the vectors the actor's head reads, v[t, d] (d over its units):

    std_time / std_units = mean_d std_t v[t, d] / std_d mean_t v[t, d]

near 0 when the vector is a constant pattern across units that the state barely moves. The
vectors are ``pooled`` (a GAT's g = mean over nodes of the node embeddings) and ``hidden`` (the
last hidden layer of the actor's MLP; for the shared head every actuator's row, as units).

What moves them: ``*_frozen`` are the same std-over-time measures with the body's configuration
held at its time mean (each point's position relative to the centre of mass, and so for a GAT
its displacement from rest and the edge offsets), every other input (velocities, the task's own
features) as played. A controller whose commands follow the body's configuration loses most of
its movement when it is frozen; one that reacts only to the centre of mass's velocity and the
task's features keeps it. On a GAT, the mean over nodes cancels the configuration to first
order: the positions relative to the centre of mass and their displacements from rest sum to
zero over the body by construction.
"""
from __future__ import annotations

import numpy as np
import torch

from .envs import describe
from .policies import ActorCritic, pinned_threads
from .simulation import DeterministicEpisode, EnvSpec, LocalEnvs


def episode_observations(model: ActorCritic, seed: int, action_mode: str = "centered",
                         episode_steps: int | None = None,
                         task_layer: str = "exact") -> np.ndarray:
    """Return the observations [T, ...] the deterministic policy acts on over one episode.

    The episode is the one training's evaluation plays for the same ``seed``, action mode and
    episode length.
    """
    envs = LocalEnvs(EnvSpec(model.task, model.body, 1, model.obs_kind, action_mode,
                             episode_steps, task_layer=task_layer))
    try:
        episode = DeterministicEpisode(model, envs, seed)
        seen = []
        while not episode.done:
            seen.append(episode.obs[0].copy())
            episode.step()
        return np.stack(seen)
    finally:
        envs.close()


def _split(v: np.ndarray) -> dict:
    """Split v [T, D]: std over time (mean over units), std across units of the time mean."""
    time_std = float(v.std(axis=0).mean())
    unit_std = float(v.mean(axis=0).std())
    return {"std_time": time_std, "std_units": unit_std,
            "ratio": time_std / unit_std if unit_std > 0 else None}


def state_dependence(model: ActorCritic, seed: int, action_mode: str = "centered",
                     episode_steps: int | None = None, task_layer: str = "exact") -> dict:
    """Return the measures above over one deterministic episode of ``model``."""
    obs = episode_observations(model, seed, action_mode, episode_steps, task_layer)
    with torch.inference_mode(), pinned_threads(1):
        parts = model.actor_parts(torch.from_numpy(obs))
        frozen = model.actor_parts(torch.from_numpy(freeze_configuration(model, obs)))
    u = parts["mean"].numpy().astype(np.float64)
    u_frozen = frozen["mean"].numpy().astype(np.float64)
    out = {"steps": int(u.shape[0]),
           "action_std_time": float(u.std(axis=0).mean()),
           "action_std_time_frozen": float(u_frozen.std(axis=0).mean()),
           "action_abs": float(np.abs(u).mean()),
           "action_spread": float(u.mean(axis=0).std())}
    for name in ("pooled", "hidden"):
        if name in parts:
            v = parts[name].numpy().astype(np.float64)
            out[name] = _split(v.reshape(v.shape[0], -1))
            v = frozen[name].numpy().astype(np.float64)
            out[name]["std_time_frozen"] = float(v.reshape(v.shape[0], -1).std(axis=0).mean())
    return out


def freeze_configuration(model: ActorCritic, obs: np.ndarray) -> np.ndarray:
    """Return ``obs`` [T, ...] with the body's configuration replaced by its time mean.

    Graph observations: node channels 0-3 (position relative to the centre of mass, its
    displacement from rest); flat ones: the relative-position block of every point.
    """
    obs = obs.copy()
    if model.obs_kind == "graph":
        obs[..., 0:4] = obs[..., 0:4].mean(axis=0)
        return obs
    layout, _, _ = describe(model.task, model.body)
    block = slice(layout.pre, layout.pre + 2 * layout.num_points)
    obs[:, block] = obs[:, block].mean(axis=0)
    return obs
