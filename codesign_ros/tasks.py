"""EvoGym's task step, computed from the simulator's state with fewer calls: the exact layer.

Each EvoGym task class (``evogym.envs``) computes a step's observation, reward and termination
in Python: it reads the robot's and the package's positions before and after the physics step
through three wrapper layers (the C++ ``Sim``, ``EvoSim`` dividing by its voxel size,
``BenchmarkBase`` multiplying by it again), seven reads a step, and takes the mean of the same
arrays up to four times. ``ExactTask`` reads each array once, keeps the centres of mass of the
state a step starts from (they are the previous step's), and does the same arithmetic in the
same order on the same arrays, so its results are EvoGym's bit for bit: test_tasks compares
both on the four paper tasks and Walker-v0, over random bodies and random actions, whole
episodes, byte by byte.

``ppo.task_layer`` picks the layer: ``exact`` (the default) or ``evogym`` (EvoGym's own classes,
the reference). A task not listed in ``EXACT_TASKS`` runs EvoGym's class under either setting.
Resets always run EvoGym's own ``reset``; the layer then reads the state the next step starts
from (``ExactTask.sync``).
"""
from __future__ import annotations

import numpy as np
from evogym.simulator_cpp import Sim

VOXEL = 0.1  # EvoSim.VOXEL_SIZE and BenchmarkBase.VOXEL_SIZE: EvoGym scales by it twice


def _read(sim, t: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """One object's [positions; velocities] [4, n] now, as EvoSim and as BenchmarkBase give them.

    EvoSim divides the C++ simulator's arrays by its voxel size, BenchmarkBase multiplies
    EvoSim's by it again; EvoGym's tasks use both (the two differ in the last bits).
    """
    evosim = np.concatenate((Sim.object_pos_at_time(sim, t, name),
                             Sim.object_vel_at_time(sim, t, name))) / VOXEL
    return evosim, evosim * VOXEL


def _row_means(x: np.ndarray) -> list[float]:
    """Return ``np.mean(x, axis=1)``, without np.mean's Python overhead.

    It is np.mean's own arithmetic: a sum, then a division by the count. Each row's sum is the
    same whatever rows lie beside it.
    """
    return (np.add.reduce(x, axis=1) / x.shape[1]).tolist()


def _relative(evosim: np.ndarray, means: list[float]) -> np.ndarray:
    """EvoGym's ``get_relative_pos_obs``: positions minus their mean, from EvoSim's arrays."""
    return (evosim[:2] - np.array([means[:2]]).T).flatten() * VOXEL


class ExactTask:
    """EvoGym's ``step`` of one task environment (``env``: the unwrapped EvoGym task).

    ``sync()`` after every EvoGym reset; then ``step(action)`` returns what EvoGym's step would
    (obs float64, reward, terminated), and ``robot_velocities`` the robot's point velocities
    [2, n] as ``object_vel_at_time`` gives them, for the graph observation.
    """

    def __init__(self, task: str, env):
        cls, observe, self._reward, self._goal = EXACT_TASKS[task]
        self._observe = observe.__get__(self)  # the task's observation, as a bound method
        if type(env).__name__ != cls:
            raise TypeError(f"{task}: the exact layer follows EvoGym's {cls}, "
                            f"not {type(env).__name__}")
        self.env = env
        self.robot_velocities: np.ndarray | None = None

    def sync(self) -> None:
        """Read the state the next step starts from.

        Call it after EvoGym's reset, or anything else that changed the simulator's state
        outside ``step``.
        """
        self._sim = sim = self.env._sim  # Catcher-v0 builds a new simulator on every reset
        indices = sim._robot_name_to_actuator_indices["robot"]
        self._action = np.zeros((indices.size, 2))
        self._action[:, 0] = indices   # EvoSim.set_action's np.stack((indices, action), 1)
        self._coms = self._observe(sim.get_time(), obs=False)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        a = np.clip(action, 0.6, 1.6)  # EvoGymBase.step; its zeroing of |a| < 1e-8 is void here
        if a.size != self._action.shape[0]:
            raise ValueError(f"expected action with {self._action.shape[0]} values but got "
                             f"action with {a.size} values for robot")
        informative = self._action.copy()
        informative[:, 1] = a.flatten()
        Sim.set_action(self._sim, "robot", informative)
        return self.observe(self._sim.step())

    def observe(self, unstable: bool) -> tuple[np.ndarray, float, bool]:
        """Finish EvoGym's step after the physics step (``unstable``: what that returned)."""
        init, (obs, final) = self._coms, self._observe(self._sim.get_time(), obs=True)
        reward, done = self._reward(self.env, init, final), unstable
        if done:
            reward -= 3.0  # "SIMULATION UNSTABLE... TERMINATING" (EvoGym prints it)
        if self._goal is not None and final[0][0] > self._goal:  # the robot's COM past the goal
            done = True
            reward += 1.0
        self._coms = final
        return obs, reward, bool(done)

    # --- observations: (coms, or (obs, coms)); coms = (robot COM, package COM) -----------

    def _package_obs(self, t: int, obs: bool):
        """PackageBase.get_obs + the robot's relative positions (Pusher, Thrower, Carrier)."""
        robot, robot_m = _read(self._sim, t, "robot")
        _, package_m = _read(self._sim, t, "package")
        rc, pc = _row_means(robot_m), _row_means(package_m)  # [x, y, vx, vy] of each COM
        self.robot_velocities = robot_m[2:]
        coms = (rc[:2], pc[:2])
        if not obs:
            return coms
        head = np.array([rc[2], rc[3], pc[0] - rc[0], pc[1] - rc[1], pc[2], pc[3]])
        return np.concatenate((head, _relative(robot, _row_means(robot)))), coms

    def _catcher_obs(self, t: int, obs: bool):
        """CatchSmallRect: package relative position, both COM velocities, package angle."""
        robot, robot_m = _read(self._sim, t, "robot")
        package, package_m = _read(self._sim, t, "package")
        rc, pc = _row_means(robot_m), _row_means(package_m)
        self.robot_velocities = robot_m[2:]
        coms = (rc[:2], pc[:2])
        if not obs:
            return coms
        rv, pv = _row_means(robot), _row_means(package)  # get_vel_com_obs: EvoSim's means
        angle = Sim.object_orientation_at_time(self._sim, t, "package")
        head = np.array([pc[0] - rc[0], pc[1] - rc[1]])
        return np.concatenate((head, np.array([rv[2], rv[3]]) * VOXEL,
                               np.array([pv[2], pv[3]]) * VOXEL, np.array([angle]),
                               _relative(robot, rv))), coms

    def _walker_obs(self, t: int, obs: bool):
        """WalkingFlat: the robot's COM velocity + its relative positions."""
        robot, robot_m = _read(self._sim, t, "robot")
        rc = _row_means(robot_m)
        self.robot_velocities = robot_m[2:]
        coms = (rc[:2], None)
        if not obs:
            return coms
        rv = _row_means(robot)
        return np.concatenate((np.array([rv[2], rv[3]]) * VOXEL, _relative(robot, rv))), coms


# --- rewards: EvoGym's expressions, in its order; init/final = (robot COM, package COM) -----

def _package_reward(env, init, final) -> float:
    """PackageBase.get_reward (Pusher-v1)."""
    (ri, pi), (rf, pf) = init, final
    reward = (pf[0] - pi[0]) * 0.75
    reward += (rf[0] - ri[0]) * 0.5
    reward += abs(ri[0] - pi[0]) - abs(rf[0] - pf[0])
    if pf[1] < env.thresh_height:
        reward += 10 * (pf[1] - pi[1])
    return reward


def _throw_reward(env, init, final) -> float:
    """ThrowSmallRect.get_reward_throw (Thrower-v0)."""
    (ri, pi), (rf, pf) = init, final
    motion_penalty = (ri[0] - rf[0]) * 0.25
    if rf[0] < 0:
        motion_penalty *= -1
    return pf[0] - pi[0] + motion_penalty


def _carry_reward(env, init, final) -> float:
    """CarrySmallRectToTable.get_reward_carry (Carrier-v1).

    EvoGym's first line (the package's progress to the table, doubled) is overwritten by its
    second (the robot's progress to x = 4); the reward is the second, as in EvoGym.
    """
    (ri, pi), (rf, pf) = init, final
    reward = abs(40 * VOXEL - ri[0]) - abs(40 * VOXEL - rf[0])
    env.thresh_height = 6.0 * VOXEL
    if pf[0] > 20 * VOXEL:
        env.thresh_height = 4.0 * VOXEL
    if pf[1] < env.thresh_height:
        reward += 10 * (pf[1] - pi[1])
    return reward


def _catch_reward(env, init, final) -> float:
    """CatchSmallRect.get_reward_catch (Catcher-v0)."""
    (ri, pi), (rf, pf) = init, final
    reward = abs(ri[0] - pi[0]) - abs(rf[0] - pf[0])
    if pf[1] < env.thresh_height:
        reward += 10 * (pf[1] - pi[1])
    return reward


def _walk_reward(env, init, final) -> float:
    """WalkingFlat: the robot's COM progress in x."""
    return final[0][0] - init[0][0]


# task -> (EvoGym class, observation, reward, goal: x of the robot's COM that ends the episode)
EXACT_TASKS = {
    "Pusher-v1": ("PushSmallRectOnOppositeSide", ExactTask._package_obs, _package_reward,
                  69 * VOXEL),
    "Thrower-v0": ("ThrowSmallRect", ExactTask._package_obs, _throw_reward, None),
    "Carrier-v1": ("CarrySmallRectToTable", ExactTask._package_obs, _carry_reward, None),
    "Catcher-v0": ("CatchSmallRect", ExactTask._catcher_obs, _catch_reward, None),
    "Walker-v0": ("WalkingFlat", ExactTask._walker_obs, _walk_reward, 99 * VOXEL),
}
