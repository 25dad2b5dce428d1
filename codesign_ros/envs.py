"""EvoGym tasks behind one small interface: flat observations for MLPs, graph ones for GATs.

Every EvoGym task's observation is the task's own features around one block of the robot's
point-mass positions relative to its centre of mass, laid out as [x_0..x_{N-1}, y_0..y_{N-1}]
(EvoGym's ``get_relative_pos_obs``). ``ObsLayout`` finds that block in the live observation, so
the same code serves any task: Pusher-v1/Thrower-v0/Carrier-v1 put 6 task features first (robot
COM velocity, box position relative to the robot, box velocity), Catcher-v0 puts 7 (box
relative position, robot and box velocity, box orientation).

Actions: a policy emits u (one entry per actuator). In the default ``centered`` mode the
simulator gets 1.1 + 0.5 * clip(u, -1, 1), so an untrained policy (u ~ 0) holds each actuator at
mid-range; ``raw`` mode hands u to EvoGym as is (which clips to [0.6, 1.6], so u ~ 0 means fully
contracted). A peer PPO implementation learned about twice as fast on Walker-v0 in the centered
mode (README, method: Actions).
"""
from __future__ import annotations

import contextlib
import io
import random
import warnings
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .graph import VOXEL_SIZE, BodyGraph, build_graph, object_voxels
from .morphology import Body, as_body

PAPER_TASKS = ("Pusher-v1", "Thrower-v0", "Carrier-v1", "Catcher-v0")
# Simulated seconds per env step. EvoGym's Sim::step() runs physics_updates_per_step = 30
# substeps (simulator_cpp/SimulatorCPP/Sim.cpp), each one RK4 step of dt = 0.0001
# (Environment.cpp), in the simulator's units (gravity 110 voxel lengths / s^2,
# PhysicsEngine.h). EvoGym's Python API exposes no dt; this is its integrator's own time.
SIM_DT = 30 * 0.0001
ACTION_MODES = ("centered", "raw")
# who computes a step's observation, reward and termination: "exact" (tasks.ExactTask, EvoGym's
# results bit for bit, fewer simulator reads) or "evogym" (EvoGym's own task classes)
TASK_LAYERS = ("exact", "evogym")
# Node feature channels (RobotEnv.graph_obs): 0-1 position relative to the COM, 2-3 its
# displacement from the rest pose, 4-5 velocity, 6-9 material mix, then the task's own features.
MATERIAL_CHANNELS = slice(6, 10)
ACTION_LOW, ACTION_HIGH = 0.6, 1.6


class UnknownTaskError(ValueError):
    """A task id that is not a registered EvoGym environment."""


def _import_evogym():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # evogym imports the deprecated pkg_resources
        with contextlib.redirect_stdout(io.StringIO()):  # and prints a banner
            import evogym.envs  # noqa: F401  (registers the tasks with gymnasium)
    import gymnasium
    return gymnasium


@lru_cache(maxsize=1)
def evogym_tasks() -> tuple[str, ...]:
    """All task ids EvoGym registers."""
    gym = _import_evogym()
    return tuple(sorted(k for k, spec in gym.registry.items()
                        if str(spec.entry_point).startswith("evogym.")))


def check_task(task: str) -> str:
    if task not in evogym_tasks():
        raise UnknownTaskError(
            f"unknown task {task!r}; EvoGym tasks are: {', '.join(evogym_tasks())}")
    return task


@dataclass(frozen=True)
class ObsLayout:
    """Where the robot's relative point positions sit in a task's flat observation.

    obs = [task features (pre) | x_0..x_{N-1} | y_0..y_{N-1} | task features (post)]
    """

    pre: int
    num_points: int
    post: int

    @property
    def dim(self) -> int:
        return self.pre + 2 * self.num_points + self.post

    @property
    def task_dim(self) -> int:
        return self.pre + self.post

    def task_columns(self) -> np.ndarray:
        """Return the indices of the task's own (body-independent) features, in order."""
        start = self.pre + 2 * self.num_points
        return np.concatenate([np.arange(self.pre), np.arange(start, start + self.post)])

    def x_column(self, node: int) -> int:
        return self.pre + node

    def y_column(self, node: int) -> int:
        return self.pre + self.num_points + node


def _find_layout(obs: np.ndarray, rel: np.ndarray, task: str) -> ObsLayout:
    n2 = rel.size
    for offset in range(obs.size - n2 + 1):
        if np.allclose(obs[offset:offset + n2], rel, atol=1e-9):
            return ObsLayout(pre=offset, num_points=n2 // 2, post=obs.size - offset - n2)
    raise ValueError(f"{task}: cannot find the robot's relative positions in its observation")


def action_to_sim(u: np.ndarray, mode: str) -> np.ndarray:
    """Map policy outputs to actuator targets in [0.6, 1.6]."""
    if mode == "centered":
        return 1.1 + 0.5 * np.clip(u, -1.0, 1.0)
    return np.clip(u, ACTION_LOW, ACTION_HIGH)


class RobotEnv:
    """One EvoGym episode stream for one body: reset/step plus the observations both policies use.

    ``step`` returns (obs, reward, terminated, truncated). The episode is truncated at the task's
    full length (its registered ``max_episode_steps``) unless ``max_steps`` is given.
    ``task_layer`` computes the step's observation, reward and termination with the exact layer
    (``tasks.ExactTask``, EvoGym's results bit for bit) or with EvoGym's own task class.
    """

    # rel. position (2), its displacement from the rest pose (2), velocity (2), material mix (4)
    LOCAL_FEATURES = 10

    def __init__(self, task: str, body, action_mode: str = "centered",
                 max_steps: int | None = None, task_layer: str = "exact"):
        check_task(task)
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        if task_layer not in TASK_LAYERS:
            raise ValueError(f"task_layer must be one of {TASK_LAYERS}, got {task_layer!r}")
        self.task = task
        self.body: Body = as_body(body)
        self.graph: BodyGraph = build_graph(self.body)
        self.action_mode = action_mode
        gym = _import_evogym()
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            # gymnasium's MuJoCo "Pusher-v5" makes it call EvoGym's Pusher-v1 out of date
            warnings.simplefilter("ignore", DeprecationWarning)
            self._env = gym.make(task, body=np.array(self.body), disable_env_checker=True)
        self._sim_env = self._env.unwrapped
        from .tasks import EXACT_TASKS, ExactTask  # imports EvoGym's simulator
        self._exact = (ExactTask(task, self._sim_env)
                       if task_layer == "exact" and task in EXACT_TASKS else None)
        spec_steps = self._env.spec.max_episode_steps
        self.max_steps = int(max_steps or spec_steps)
        self._t = 0
        obs, _ = self._env.reset()
        if self._exact is not None:
            self._exact.sync()
        self.layout = _find_layout(np.asarray(obs, dtype=np.float64),
                                   self._sim_env.get_relative_pos_obs("robot"), task)
        if self.layout.num_points != self.graph.num_nodes:
            raise RuntimeError(f"simulator has {self.layout.num_points} robot points, "
                               f"BuildGraph {self.graph.num_nodes}")
        features = _TASK_FEATURES.setdefault(task, (self.layout.pre, self.layout.post))
        if features != (self.layout.pre, self.layout.post):
            raise RuntimeError(f"{task}: {self.layout.pre} + {self.layout.post} task features "
                               f"around the robot's positions, {features} for another body")
        self.num_actuators = self.graph.num_actuators
        self._materials = self.graph.node_materials[:, 1:].astype(np.float32)
        rest = self.graph.rest_positions()
        self._rest_rel = (rest - rest.mean(axis=0)).astype(np.float32)
        self._task_cols = self.layout.task_columns()  # fixed per env; used every step
        self._voxels = None  # per object: materials and corner points, for scene()

    @property
    def obs_dim(self) -> int:
        return self.layout.dim

    @property
    def node_feature_dim(self) -> int:
        return self.LOCAL_FEATURES + self.layout.task_dim

    def reset(self, seed: int | None = None) -> np.ndarray:
        # Some tasks (Catcher-v0) place their objects with Python's global `random`.
        if seed is not None:
            random.seed(int(seed))
        with contextlib.redirect_stdout(io.StringIO()):
            obs, _ = self._env.reset(seed=None if seed is None else int(seed))
        if self._exact is not None:
            self._exact.sync()
        self._t = 0
        return np.asarray(obs, dtype=np.float32)

    def step(self, u: np.ndarray):
        action = action_to_sim(np.asarray(u, dtype=np.float64), self.action_mode)
        if self._exact is not None:
            obs, reward, terminated = self._exact.step(action)
        else:
            with contextlib.redirect_stdout(io.StringIO()):  # EvoGym prints on unstable sims
                obs, reward, terminated, _, _ = self._sim_env.step(action)
        self._t += 1
        truncated = (not terminated) and self._t >= self.max_steps
        return np.asarray(obs, dtype=np.float32), float(reward), bool(terminated), truncated

    def point_positions(self) -> np.ndarray:
        """[N, 2] world positions of the robot's point masses now."""
        s = self._sim_env
        return s.object_pos_at_time(s.get_time(), "robot").T.copy()

    def point_velocities(self) -> np.ndarray:
        """[N, 2] velocities of the robot's point masses now."""
        if self._exact is not None:  # read by the exact layer's step or reset already
            return self._exact.robot_velocities.T.copy()
        s = self._sim_env
        return s.object_vel_at_time(s.get_time(), "robot").T.copy()

    def graph_obs(self, obs: np.ndarray) -> np.ndarray:
        """Node features [N, F] of the current state, built from the flat obs ``obs``.

        Columns: position relative to the centre of mass (x, y); the same minus its value in the
        rest pose, i.e. the body's deformation (dx, dy); velocity (vx, vy); fraction of
        rigid/soft/h-act/v-act voxels among those using the node; then the task's own features
        (the same on every node). Channels 0-1 also give the edge features.
        """
        lay, n = self.layout, self.layout.num_points
        rel = np.stack([obs[lay.pre:lay.pre + n], obs[lay.pre + n:lay.pre + 2 * n]], axis=1)
        vel = self.point_velocities().astype(np.float32)
        task = np.broadcast_to(obs[self._task_cols], (n, lay.task_dim))
        return np.concatenate([rel, rel - self._rest_rel, vel, self._materials, task],
                              axis=1).astype(np.float32)

    def scene(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Return every simulator object now, voxel by voxel.

        Each is (name, materials [V], polygons [V, 4, 2] world corners in drawing order TL, TR,
        BR, BL). The robot is among them as "robot".
        """
        if self._voxels is None:
            self._voxels = {name: object_voxels(obj.get_structure())
                            for name, obj in self._sim_env.world.objects.items()}
        s, out = self._sim_env, []
        for name, (materials, corners) in self._voxels.items():
            pos = s.object_pos_at_time(s.get_time(), name).T
            out.append((name, materials, pos[corners[:, [0, 1, 3, 2]]]))
        return out

    def close(self):
        with contextlib.suppress(Exception):
            self._env.close()


# task -> (pre, post): the task's own features before and after the robot's positions in its
# observation, the same for every body; filled by the first RobotEnv of the task in this process
_TASK_FEATURES: dict[str, tuple[int, int]] = {}


def describe(task: str, body) -> tuple[ObsLayout, int, int]:
    """(ObsLayout, node feature dim, number of actuators) of ``body`` on ``task``.

    The sizes come from ``build_graph`` (points, actuators) and the task's feature counts; an
    EvoGym environment is built only for a task no RobotEnv of this process has seen yet.
    """
    body = as_body(body)
    if check_task(task) not in _TASK_FEATURES:
        RobotEnv(task, body).close()
    pre, post = _TASK_FEATURES[task]
    graph = build_graph(body)
    return (ObsLayout(pre, graph.num_nodes, post), RobotEnv.LOCAL_FEATURES + pre + post,
            graph.num_actuators)


EDGE_SCALE = 1.0 / VOXEL_SIZE  # edge features are given to the GAT in voxel units
