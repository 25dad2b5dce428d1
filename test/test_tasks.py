"""The exact task layer against EvoGym's own task classes: equal bit for bit."""
import contextlib
import io

import numpy as np
import pytest
from conftest import PAPER_TASKS

from codesign_ros.envs import RobotEnv
from codesign_ros.morphology import random_body
from codesign_ros.tasks import EXACT_TASKS

TASKS = (*PAPER_TASKS, "Walker-v0")


def _pair(task, body):
    """Two environments of one body: EvoGym's task class, and the exact layer."""
    ref = RobotEnv(task, body, task_layer="evogym")
    exact = RobotEnv(task, body, task_layer="exact")
    assert ref._exact is None and exact._exact is not None
    return ref, exact


def _evogym_step(env, action):
    with contextlib.redirect_stdout(io.StringIO()):
        obs, reward, terminated, _, _ = env._sim_env.step(action.copy())
    return np.asarray(obs), reward, terminated


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _assert_same(evogym, exact, where):
    (r_obs, r_reward, r_term), (e_obs, e_reward, e_term) = evogym, exact
    assert _same_bits(r_obs, e_obs), f"{where}: observations differ"
    assert _same_bits(np.float64(r_reward), np.float64(e_reward)), f"{where}: rewards differ"
    assert bool(r_term) == e_term, f"{where}: terminations differ"


class _PhysicsSteps:
    """Records what each physics step of ``env``'s simulator returned (True: unstable)."""

    def __init__(self, env):
        self.env, self.results = env, []

    def watch(self):  # again after every reset: Catcher-v0 builds a new simulator then
        sim = self.env._sim_env._sim
        step = type(sim).step
        sim.step = lambda: self.results.append(step(sim)) or self.results[-1]


@pytest.mark.parametrize("task", TASKS)
def test_the_exact_layer_computes_evogyms_step_bit_for_bit(task):
    """Random bodies, random actions, whole episodes: EvoGym's task class steps the simulator,
    and after each step the exact layer computes the observation, reward and termination from
    the simulator's state, as it does in its own step; both must be the same bytes. The graph
    observation, whose velocities the exact layer reads, is compared against EvoGym's reads."""
    rng = np.random.default_rng(sum(map(ord, task)))
    for body_no in range(2):
        env = RobotEnv(task, random_body((5, 5), rng), task_layer="exact")
        layer, physics = env._exact, _PhysicsSteps(env)
        env.reset(int(rng.integers(2**31)))
        physics.watch()
        for t in range(env.max_steps):
            action = rng.uniform(0.6, 1.6, env.num_actuators)
            evogym = _evogym_step(env, action)
            exact = layer.observe(physics.results[-1])
            _assert_same(evogym, exact, f"{task} body {body_no} step {t}")
            s = env._sim_env
            velocities = s.object_vel_at_time(s.get_time(), "robot").T
            assert _same_bits(env.point_velocities(), velocities)
            if evogym[2]:
                break
        assert len(physics.results) == t + 1
        env.close()


@pytest.mark.parametrize("task", TASKS)
def test_the_exact_layers_own_steps_are_evogyms(task):
    """Both layers step two simulators of one body alike, with actions beyond EvoGym's clip
    range, through a reset and the first steps of a second episode."""
    rng = np.random.default_rng(sum(map(ord, task)) + 1)
    ref, exact = _pair(task, random_body((5, 5), rng))
    for episode in range(2):
        seed = int(rng.integers(2**31))
        assert _same_bits(ref.reset(seed), exact.reset(seed))
        for t in range(40):
            action = rng.uniform(0.3, 1.9, ref.num_actuators)
            evogym = _evogym_step(ref, action)
            _assert_same(evogym, exact._exact.step(action.copy()),
                         f"{task} episode {episode} step {t}")
            flat = evogym[0].astype(np.float32)
            assert _same_bits(ref.graph_obs(flat), exact.graph_obs(flat))
    ref.close()
    exact.close()


@pytest.mark.parametrize("task", ["Pusher-v1", "Walker-v0"])
def test_the_goal_ends_the_episode_alike(task):
    """The robot put past the task's goal: both end the episode with EvoGym's bonus."""
    body = np.array([[3, 3, 3], [3, 0, 3], [1, 0, 1]])
    ref, exact = _pair(task, body)
    ref.reset(0)
    exact.reset(0)
    goal = EXACT_TASKS[task][3]
    start = ref.point_positions().mean(axis=0)[0]
    for env in (ref, exact):  # the simulator's own units: metres, as the goal
        env._sim_env._sim.translate_object(goal - start + 0.3, 0.0, "robot")
    exact._exact.sync()
    action = np.full(ref.num_actuators, 1.1)
    evogym = _evogym_step(ref, action)
    assert evogym[2], "the robot past the goal ends EvoGym's episode"
    _assert_same(evogym, exact._exact.step(action), f"{task} past the goal")


def test_a_task_the_layer_does_not_cover_runs_evogyms_class():
    env = RobotEnv("Climber-v0", np.array([[3, 3], [3, 3]]), task_layer="exact")
    assert env._exact is None
    env.reset(0)
    env.step(np.zeros(env.num_actuators))
    env.close()


def test_an_unknown_task_layer_is_a_clear_error():
    with pytest.raises(ValueError, match="task_layer must be one of"):
        RobotEnv("Walker-v0", np.array([[3, 3], [3, 3]]), task_layer="fast")
