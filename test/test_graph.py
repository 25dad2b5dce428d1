import numpy as np
import pytest
from conftest import PAPER_TASKS

from codesign_ros.envs import RobotEnv, describe
from codesign_ros.graph import build_graph, node_correspondence
from codesign_ros.morphology import mutate, random_body


@pytest.mark.parametrize("task", PAPER_TASKS)
def test_build_graph_matches_the_live_simulator(task, rng):
    for _ in range(25):
        body = random_body((5, 5), rng)
        graph = build_graph(body)
        env = RobotEnv(task, body)
        env.reset(0)
        sim = env.point_positions()
        assert sim.shape == (graph.num_nodes, 2)
        rest = graph.rest_positions()
        np.testing.assert_allclose(sim - sim[0], rest - rest[0], atol=1e-6)
        sim_act = np.asarray(env._sim_env.get_actuator_indices("robot"))
        cols = body.shape[1]
        np.testing.assert_array_equal(sim_act, graph.actuator_cells[:, 0] * cols
                                      + graph.actuator_cells[:, 1])
        env.close()


def test_diagonal_only_contact_keeps_two_point_masses():
    # voxels (0,0) and (1,1) touch at one corner but are not connected neighbours
    body = np.array([[3, 3], [0, 3]])
    g = build_graph(body)
    assert g.num_nodes == 8  # 3 voxels in an L share 8 corners
    body = np.array([[3, 0], [3, 3], [0, 3]])
    g = build_graph(body)
    cells = [tuple(c) for c in g.node_cells]
    assert len(cells) == len(set(cells))


def test_edges_are_voxel_sides_in_both_directions(rng):
    for _ in range(30):
        g = build_graph(random_body((5, 5), rng))
        src, dst = g.edge_index
        pairs = set(zip(src.tolist(), dst.tolist()))
        assert all((b, a) in pairs for a, b in pairs)
        assert not any(a == b for a, b in pairs)
        offsets = np.abs(g.node_cells[src] - g.node_cells[dst]).sum(axis=1)
        assert np.all(offsets == 1)  # unit lattice steps along sides, never diagonals
        # a voxel's four sides are edges
        for tl, tr, bl, br in g.voxel_corners:
            for a, b in ((tl, tr), (bl, br), (tl, bl), (tr, br)):
                assert (a, b) in pairs


def test_edge_features_are_source_minus_target_offsets():
    g = build_graph(np.array([[3, 3]]))
    pos = g.rest_positions()
    e = g.edge_features(pos)
    src, dst = g.edge_index
    np.testing.assert_allclose(e, pos[src] - pos[dst])


def test_node_correspondence_matches_by_grid_position(rng):
    for _ in range(30):
        parent = random_body((5, 5), rng)
        child = mutate(parent, rng)
        gp, gc = build_graph(parent), build_graph(child)
        same = node_correspondence(gp, gp)
        np.testing.assert_array_equal(same, np.arange(gp.num_nodes))
        match = node_correspondence(gc, gp)
        hit = match >= 0
        np.testing.assert_array_equal(gc.node_cells[hit], gp.node_cells[match[hit]])
        parent_cells = {tuple(c) for c in gp.node_cells}
        for i in np.flatnonzero(~hit):
            # unmatched only where the parent has no point there, or fewer duplicates of it
            cell = tuple(gc.node_cells[i])
            assert cell not in parent_cells or sum(
                tuple(c) == cell for c in gc.node_cells) > sum(
                tuple(c) == cell for c in gp.node_cells)


def test_correspondence_accepts_bodies_as_well_as_graphs(rng):
    parent = random_body((5, 5), rng)
    child = mutate(parent, rng)
    np.testing.assert_array_equal(node_correspondence(child, parent),
                                  node_correspondence(build_graph(child), build_graph(parent)))


@pytest.mark.parametrize("task", [*PAPER_TASKS, "Walker-v0"])
def test_describe_gives_a_live_environments_sizes_without_building_one(task, rng, monkeypatch):
    from codesign_ros import envs
    bodies = [random_body((5, 5), rng) for _ in range(6)]
    live = []
    for body in bodies[:3]:
        env = RobotEnv(task, body)
        live.append((env.layout, env.node_feature_dim, env.num_actuators))
        env.close()
    monkeypatch.setattr(envs.RobotEnv, "__init__", lambda *a, **k: pytest.fail("built an env"))
    assert [describe(task, body) for body in bodies[:3]] == live
    for body in bodies[3:]:  # bodies no environment was built for
        layout, node_dim, actuators = describe(task, body)
        graph = build_graph(body)
        assert (layout.num_points, actuators) == (graph.num_nodes, graph.num_actuators)
        assert (layout.pre, layout.post) == (live[0][0].pre, live[0][0].post)
        assert node_dim == live[0][1]
