"""Core pieces checked against references computed here, independently of the code under test.

1. RobotEnv.graph_obs: every column block against the live simulator (point positions,
   velocities, EvoGym's own task features) and a hand-written material count.
2. ppo.gae: against an explicit double loop over the truncated discounted sum of TD errors, and
   a case worked out by hand.
3. envs.action_to_sim: exact values, range, and the action-mode check.
4. policies.RunningNorm: against numpy statistics of all samples combined with the prior.
"""
import numpy as np
import pytest
import torch
from conftest import PAPER_TASKS
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from codesign_ros.envs import ACTION_HIGH, ACTION_LOW, MATERIAL_CHANNELS, RobotEnv, action_to_sim
from codesign_ros.policies import RunningNorm
from codesign_ros.ppo import gae

VOXEL = 0.1  # EvoGym's BenchmarkBase world units per voxel
# The brief's body: all h-act with a 3-voxel hole (every node's material mix is [0, 0, 1, 0]),
# and a mixed one so that the material fractions differ from node to node.
H_ACT_BODY = np.array([[3, 3, 3, 3, 3],
                       [3, 3, 3, 3, 3],
                       [3, 3, 0, 3, 3],
                       [3, 3, 0, 3, 3],
                       [3, 3, 0, 3, 3]])
MIXED_BODY = np.array([[1, 2, 3, 4, 3],
                       [3, 4, 2, 1, 4],
                       [2, 3, 0, 3, 2],
                       [4, 1, 0, 4, 3],
                       [3, 3, 0, 3, 4]])
# Task features before the robot's relative positions, from EvoGym's task definitions
# (PackageBase.get_obs: 6; CatchSmallRect adds the box orientation: 7), none after them.
TASK_FEATURES_BEFORE = {"Pusher-v1": 6, "Thrower-v0": 6, "Carrier-v1": 6, "Catcher-v0": 7}
F32 = dict(rtol=0, atol=2e-6)  # graph_obs is float32; values here are O(1) world units


# ---------------------------------------------------------------------------------------------
# 1. graph_obs


def _sim_state(env, name):
    """World positions and velocities [P, 2] of a simulator object, straight from EvoGym."""
    s = env._sim_env
    t = s.get_time()
    return s.object_pos_at_time(t, name).T.copy(), s.object_vel_at_time(t, name).T.copy()


def _expected_task_features(env, task):
    """The task's own features, rebuilt from the simulator state as EvoGym defines them."""
    rp, rv = _sim_state(env, "robot")
    bp, bv = _sim_state(env, "package")
    robot_com, robot_vel = rp.mean(0), rv.mean(0)
    box_rel, box_vel = bp.mean(0) - robot_com, bv.mean(0)
    if task == "Catcher-v0":
        ort = np.atleast_1d(env._sim_env.get_ort_obs("package"))
        return np.concatenate([box_rel, robot_vel, box_vel, ort])
    return np.concatenate([robot_vel, box_rel, box_vel])


def _expected_materials(body, voxel_cells, voxel_corners, num_nodes):
    """[N, 4] fraction of rigid, soft, h-act, v-act voxels among the voxels using each node."""
    counts = np.zeros((num_nodes, 4))
    uses = np.zeros(num_nodes)
    for v in range(len(voxel_cells)):
        r, c = voxel_cells[v]
        material = body[r, c]
        assert 1 <= material <= 4
        for corner in range(4):
            node = voxel_corners[v][corner]
            counts[node, material - 1] += 1
            uses[node] += 1
    assert np.all(uses >= 1)
    return counts / uses[:, None]


def _check_voxel_corners_against_simulator(env, rest):
    """voxel_corners (which the material reference uses) name the simulator's own points at each
    voxel's TL, TR, BL, BR corners: checked on the rest pose the simulator starts in."""
    body, g = env.body, env.graph
    rows = body.shape[0]
    origin = rest.min(axis=0)  # the bodies here fill column 0 and the bottom row
    expected_voxels = [(r, c) for r in range(rows) for c in range(body.shape[1]) if body[r, c]]
    assert [tuple(x) for x in g.voxel_cells] == expected_voxels
    for (r, c), corners in zip(g.voxel_cells, g.voxel_corners):
        offsets = [(c, rows - r), (c + 1, rows - r), (c, rows - r - 1), (c + 1, rows - r - 1)]
        for node, (x, y) in zip(corners, offsets):
            np.testing.assert_allclose(rest[node] - origin, np.array([x, y]) * VOXEL, atol=1e-9)


def _check_graph_obs(env, task, flat, rest_rel, materials):
    g = env.graph_obs(flat)
    pos, vel = _sim_state(env, "robot")
    n = pos.shape[0]
    lay = env.layout
    assert g.shape == (n, 10 + lay.task_dim)
    assert g.dtype == np.float32

    # 0-1: positions relative to the centre of mass (EvoGym: position minus mean position)
    rel = pos - pos.mean(axis=0)
    np.testing.assert_allclose(g[:, 0:2], rel, **F32)
    for i in range(n):  # the flat observation holds them at layout's x/y columns
        assert abs(flat[lay.x_column(i)] - rel[i, 0]) < 2e-6
        assert abs(flat[lay.y_column(i)] - rel[i, 1]) < 2e-6
    # 2-3: the same minus the rest pose's offsets from the rest centroid
    np.testing.assert_allclose(g[:, 2:4], rel - rest_rel, **F32)
    # 4-5: point velocities, and their mean is EvoGym's robot COM velocity feature
    np.testing.assert_allclose(g[:, 4:6], vel, rtol=1e-6, atol=1e-6)
    # 6-9: material mix
    np.testing.assert_array_equal(g[:, MATERIAL_CHANNELS], materials.astype(np.float32))
    np.testing.assert_allclose(g[:, 6:10], materials, atol=1e-7)
    # 10-: the task's own features, identical on every node
    task_cols = np.array([c for c in range(flat.size)
                          if not lay.pre <= c < lay.pre + 2 * n])
    for i in range(n):
        np.testing.assert_array_equal(g[i, 10:], flat[task_cols])
        np.testing.assert_array_equal(g[i, 10:], flat[lay.task_columns()])
    np.testing.assert_allclose(g[0, 10:], _expected_task_features(env, task),
                               rtol=1e-5, atol=1e-5)
    return g


@pytest.mark.parametrize("body", [H_ACT_BODY, MIXED_BODY], ids=["h-act", "mixed"])
@pytest.mark.parametrize("task", PAPER_TASKS)
def test_graph_obs_columns_match_the_live_simulator(task, body):
    env = RobotEnv(task, body)
    try:
        # the observation layout EvoGym's task defines
        lay = env.layout
        n_voxels = int((body != 0).sum())
        assert lay.pre == TASK_FEATURES_BEFORE[task]
        assert lay.post == 0
        assert lay.task_dim == TASK_FEATURES_BEFORE[task]
        assert lay.num_points == env.graph.num_nodes
        assert env.node_feature_dim == 10 + lay.task_dim
        assert MATERIAL_CHANNELS == slice(6, 10)
        assert env.num_actuators == int(np.isin(body, (3, 4)).sum())
        assert len(env.graph.voxel_cells) == n_voxels

        flat = env.reset(seed=3)
        assert flat.shape == (lay.dim,)
        rest, _ = _sim_state(env, "robot")  # the simulator starts in the rest pose
        _check_voxel_corners_against_simulator(env, rest)
        rest_rel = rest - rest.mean(axis=0)
        graph_rest = env.graph.rest_positions()
        np.testing.assert_allclose(rest_rel, graph_rest - graph_rest.mean(axis=0), atol=1e-9)
        materials = _expected_materials(body, env.graph.voxel_cells, env.graph.voxel_corners,
                                        rest.shape[0])
        if len(np.unique(body[body != 0])) > 1:
            assert len({tuple(m) for m in materials}) > 5  # the mixes really differ

        g = _check_graph_obs(env, task, flat, rest_rel, materials)
        np.testing.assert_allclose(g[:, 2:4], 0.0, atol=2e-6)  # undeformed at reset

        idx = np.arange(env.num_actuators)
        deformation = 0.0
        for k in range(8):
            u = np.sin(0.9 * k + 1.7 * idx)  # in [-1, 1], different per actuator and step
            flat, _, terminated, _ = env.step(u)
            assert not terminated
            g = _check_graph_obs(env, task, flat, rest_rel, materials)
            deformation = max(deformation, float(np.abs(g[:, 2:4]).max()))
        assert deformation > 1e-3  # the body really moved away from its rest pose
        assert np.abs(g[:, 4:6]).max() > 1e-2  # and the velocities are not trivially zero
    finally:
        env.close()


# ---------------------------------------------------------------------------------------------
# 2. GAE


def _gae_reference(rewards, values, dones, next_value, next_done, gamma, lam):
    """A_t = sum_{l>=0} (gamma lam)^l delta_{t+l}, stopped after the step that ends the episode,
    with delta_t = r_t + gamma V_{t+1} (1 - d_{t+1}) - V_t. dones[t] = 1 marks step t as the
    first of a new episode (step t-1 ended one); V_n, d_n are next_value, next_done."""
    r, v, d = (np.asarray(x, dtype=np.float64) for x in (rewards, values, dones))
    n, b = r.shape
    v_ext = np.concatenate([v, np.asarray(next_value, dtype=np.float64)[None]], axis=0)
    d_ext = np.concatenate([d, np.asarray(next_done, dtype=np.float64)[None]], axis=0)
    delta = np.zeros((n, b))
    for t in range(n):
        for j in range(b):
            delta[t, j] = r[t, j] + gamma * v_ext[t + 1, j] * (1 - d_ext[t + 1, j]) - v[t, j]
    adv = np.zeros((n, b))
    for j in range(b):
        for t in range(n):
            total = 0.0
            for k in range(n - t):
                total += (gamma * lam) ** k * delta[t + k, j]
                if d_ext[t + k + 1, j]:  # step t+k was the episode's last
                    break
            adv[t, j] = total
    return adv


def test_gae_matches_truncated_discounted_sum_of_td_errors():
    gen = np.random.default_rng(7)
    n, b, gamma, lam = 7, 3, 0.9, 0.8
    rewards = gen.normal(0.5, 2.0, (n, b))
    values = gen.normal(-1.0, 3.0, (n, b))
    next_value = gen.normal(0.0, 3.0, b)
    dones = np.zeros((n, b))
    dones[0, :] = 1          # ignored: concerns the step before the rollout
    dones[3, 0] = 1          # env 0: an episode ends at step 2 ...
    dones[1, 1] = dones[2, 1] = dones[6, 1] = 1  # env 1: one-step episode, end at step 5
    next_done = np.array([1.0, 0.0, 0.0])  # ... and env 0's last step ends one; env 2 never
    t = lambda x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    adv, ret = gae(t(rewards), t(values), t(dones), t(next_value), t(next_done), gamma, lam)
    assert adv.dtype == torch.float64 and adv.shape == (n, b)
    expected = _gae_reference(rewards, values, dones, next_value, next_done, gamma, lam)
    np.testing.assert_allclose(adv.numpy(), expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ret.numpy(), expected + values, rtol=1e-12, atol=1e-12)
    # the episode ends really cut the sums: without them the answer differs at those steps
    no_ends = _gae_reference(rewards, values, np.zeros((n, b)), next_value, np.zeros(b),
                             gamma, lam)
    assert not np.allclose(no_ends[:, :2], expected[:, :2])
    np.testing.assert_allclose(no_ends[:, 2], expected[:, 2], rtol=1e-12)


@pytest.mark.parametrize("dones, next_done, advantages", [
    # gamma = lam = 0.5, r = [1, 2], V = [0.5, 1], next value 4.
    # No episode end: delta_1 = 2 + 0.5*4 - 1 = 3, delta_0 = 1 + 0.5*1 - 0.5 = 1,
    #   A_1 = 3, A_0 = 1 + 0.25*3 = 1.75.
    ([0, 0], 0, [1.75, 3.0]),
    # Step 0 ends an episode (d_1 = 1): delta_0 = 1 - 0.5 = 0.5 and A_0 = delta_0 = 0.5;
    #   A_1 = 3 as before.
    ([0, 1], 0, [0.5, 3.0]),
    # The rollout's last step ends one (next_done = 1): delta_1 = 2 - 1 = 1 = A_1,
    #   delta_0 = 1, A_0 = 1 + 0.25*1 = 1.25.
    ([0, 0], 1, [1.25, 1.0]),
])
def test_gae_two_step_example_worked_by_hand(dones, next_done, advantages):
    col = lambda x: torch.tensor(x, dtype=torch.float64).reshape(-1, 1)  # noqa: E731
    values = col([0.5, 1.0])
    adv, ret = gae(col([1.0, 2.0]), values, col([float(d) for d in dones]),
                   torch.tensor([4.0], dtype=torch.float64),
                   torch.tensor([float(next_done)], dtype=torch.float64), 0.5, 0.5)
    np.testing.assert_allclose(adv[:, 0].numpy(), advantages, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ret[:, 0].numpy(), np.array(advantages) + [0.5, 1.0],
                               rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# 3. action_to_sim


def test_centered_actions_map_minus_one_zero_one_to_actuator_range():
    u = np.array([-1.0, -0.5, 0.0, 0.5, 1.0, -3.0, 2.5, -1e9, 1e9])
    expected = np.array([0.6, 0.85, 1.1, 1.35, 1.6, 0.6, 1.6, 0.6, 1.6])
    np.testing.assert_allclose(action_to_sim(u, "centered"), expected, rtol=0, atol=1e-12)


def test_raw_actions_are_clipped_to_actuator_range():
    u = np.array([-1.0, 0.0, 0.6, 0.75, 1.0, 1.6, 2.0, 1e9])
    expected = np.array([0.6, 0.6, 0.6, 0.75, 1.0, 1.6, 1.6, 1.6])
    np.testing.assert_array_equal(action_to_sim(u, "raw"), expected)
    assert (ACTION_LOW, ACTION_HIGH) == (0.6, 1.6)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.integers(1, 12),
              elements=st.floats(allow_nan=False, allow_infinity=True, width=64)),
       st.sampled_from(["centered", "raw"]))
def test_actions_always_land_in_actuator_range(u, mode):
    out = action_to_sim(u, mode)
    assert out.shape == u.shape
    assert np.all(out >= 0.6) and np.all(out <= 1.6)
    if mode == "centered":  # monotone and affine inside [-1, 1]
        inside = np.abs(u) <= 1
        np.testing.assert_allclose(out[inside], 1.1 + 0.5 * u[inside], rtol=0, atol=1e-12)
        order = np.argsort(u, kind="stable")
        assert np.all(np.diff(out[order]) >= 0)


def test_unknown_action_mode_is_rejected():
    with pytest.raises(ValueError):
        RobotEnv("Pusher-v1", H_ACT_BODY, action_mode="bogus")


# ---------------------------------------------------------------------------------------------
# 4. RunningNorm

PRIOR_COUNT = 1e-4


def _with_prior(samples, prior_mean=0.0, prior_var=1.0, prior_count=PRIOR_COUNT):
    """Mean and population variance of the samples pooled with a prior of weight prior_count
    (mean prior_mean, variance prior_var): the exact pooled-moments combination."""
    n = samples.shape[0]
    m, v = samples.mean(axis=0), samples.var(axis=0, ddof=0)
    total = prior_count + n
    mean = (prior_count * prior_mean + n * m) / total
    var = (prior_count * prior_var + n * v
           + (m - prior_mean) ** 2 * prior_count * n / total) / total
    return mean, var, total


def _batches(shape, sizes, seed):
    gen = np.random.default_rng(seed)
    size = int(np.prod(shape))
    loc = np.linspace(-4.0, 6.0, size).reshape(shape)
    scale = np.linspace(0.3, 5.0, size)[::-1].reshape(shape)
    return [(loc + scale * gen.standard_normal((k,) + shape)).astype(np.float32) for k in sizes]


@pytest.mark.parametrize("shape", [5, (3, 4)], ids=["5", "3x4"])
def test_running_norm_matches_numpy_statistics_of_all_samples(shape):
    trailing = (shape,) if isinstance(shape, int) else shape
    norm = RunningNorm(shape)
    assert norm.mean.shape == norm.var.shape == norm.count.shape == trailing
    batches = _batches(trailing, (1, 7, 32, 4, 100), seed=11)
    for i, batch in enumerate(batches):
        x = torch.from_numpy(batch)
        if i == 3:  # leading dimensions are flattened: 4 samples as [2, 2, *shape]
            x = x.reshape((2, 2) + trailing)
        norm.update(x)
    allx = np.concatenate(batches).astype(np.float64)
    mean, var, total = _with_prior(allx)
    np.testing.assert_allclose(norm.mean.numpy(), mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(norm.var.numpy(), var, rtol=1e-9)
    np.testing.assert_allclose(norm.count.numpy(), np.full(trailing, total), rtol=1e-12)
    # plain numpy statistics differ from these only through the prior's weight c0 = 1e-4 (of
    # n = 144 samples): |mean - m| = c0 |m| / (c0 + n) and |var - v| <= c0 (1 + v + m^2) / n
    m, v, n = allx.mean(0), allx.var(0, ddof=0), allx.shape[0]
    assert np.all(np.abs(norm.mean.numpy() - m) <= 1.001 * PRIOR_COUNT * np.abs(m) / n)
    assert np.all(np.abs(norm.var.numpy() - v) <= 1.001 * PRIOR_COUNT * (1 + v + m ** 2) / n)

    # forward: clip((x - mean) / sqrt(var + 1e-8), -10, 10), with values far enough to clip
    gen = np.random.default_rng(5)
    probe = (mean + np.sqrt(var) * gen.normal(0, 6, (64,) + trailing)).astype(np.float32)
    z_ref = np.clip((probe.astype(np.float64) - mean) / np.sqrt(var + 1e-8), -10, 10)
    assert (np.abs(z_ref) == 10).any() and (np.abs(z_ref) < 10).any()
    z = norm(torch.from_numpy(probe))
    assert z.dtype == torch.float32 and z.shape == probe.shape
    np.testing.assert_allclose(z.numpy(), z_ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shape, index", [(5, [1, 3]), ((3, 4), 1), ((3, 4), [0, 2])])
def test_reset_elements_restores_the_prior_only_there(shape, index):
    trailing = (shape,) if isinstance(shape, int) else shape
    norm = RunningNorm(shape)
    first, second = _batches(trailing, (20, 9), seed=3)
    norm.update(torch.from_numpy(first))
    before = {k: getattr(norm, k).clone() for k in ("mean", "var", "count")}
    norm.reset_elements(index)
    hit = np.zeros(trailing[0], dtype=bool)
    hit[index] = True
    np.testing.assert_array_equal(norm.mean.numpy()[hit], 0.0)
    np.testing.assert_array_equal(norm.var.numpy()[hit], 1.0)
    np.testing.assert_array_equal(norm.count.numpy()[hit], PRIOR_COUNT)
    for k, old in before.items():
        np.testing.assert_array_equal(getattr(norm, k).numpy()[~hit], old.numpy()[~hit])
    # afterwards each element moves at its own pace: reset ones see only the new batch
    norm.update(torch.from_numpy(second))
    fresh_mean, fresh_var, fresh_count = _with_prior(second.astype(np.float64))
    all_mean, all_var, all_count = _with_prior(np.concatenate([first, second]).astype(np.float64))
    np.testing.assert_allclose(norm.mean.numpy()[hit], fresh_mean[hit], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(norm.var.numpy()[hit], fresh_var[hit], rtol=1e-9)
    np.testing.assert_allclose(norm.count.numpy()[hit], fresh_count, rtol=1e-12)
    np.testing.assert_allclose(norm.mean.numpy()[~hit], all_mean[~hit], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(norm.var.numpy()[~hit], all_var[~hit], rtol=1e-9)
    np.testing.assert_allclose(norm.count.numpy()[~hit], all_count, rtol=1e-12)


def test_old_state_dict_with_scalar_count_loads_and_keeps_running():
    gen = np.random.default_rng(2)
    mean = gen.normal(1.0, 2.0, (3, 4))
    var = gen.uniform(0.5, 3.0, (3, 4))
    old = {"mean": torch.tensor(mean), "var": torch.tensor(var),
           "count": torch.tensor(37.0, dtype=torch.float64)}
    norm = RunningNorm((3, 4))
    norm.load_state_dict(old)
    assert norm.count.shape == (3, 4)
    np.testing.assert_array_equal(norm.count.numpy(), 37.0)
    np.testing.assert_array_equal(norm.mean.numpy(), mean)
    np.testing.assert_array_equal(norm.var.numpy(), var)
    assert old["count"].dim() == 0  # the caller's dict is left as it was
    # the loaded statistics carry on as 37 samples' worth
    (batch,) = _batches((3, 4), (10,), seed=4)
    norm.update(torch.from_numpy(batch))
    exp_mean, exp_var, exp_count = _with_prior(batch.astype(np.float64), mean, var, 37.0)
    np.testing.assert_allclose(norm.mean.numpy(), exp_mean, rtol=1e-9)
    np.testing.assert_allclose(norm.var.numpy(), exp_var, rtol=1e-9)
    np.testing.assert_allclose(norm.count.numpy(), exp_count, rtol=1e-12)
