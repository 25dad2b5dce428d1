"""Property tests over arbitrary bodies (hypothesis): invariants that must hold for any input."""
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from codesign_ros.graph import build_graph, node_correspondence
from codesign_ros.morphology import (
    InvalidBodyError,
    body_from_hash,
    body_hash,
    check_body,
    is_valid,
    mutate,
)

shapes = st.tuples(st.integers(1, 6), st.integers(1, 6))
bodies = shapes.flatmap(lambda s: arrays(np.int64, s, elements=st.integers(0, 4)))


@settings(max_examples=300, deadline=None)
@given(bodies)
def test_any_body_is_either_valid_or_rejected_with_a_reason(body):
    if is_valid(body):
        assert np.array_equal(check_body(body), body)
        assert np.array_equal(body_from_hash(body_hash(body)), body)
    else:
        with pytest.raises(InvalidBodyError, match="invalid body: "):
            check_body(body)


@settings(max_examples=200, deadline=None)
@given(bodies)
def test_build_graph_invariants_hold_for_every_valid_body(body):
    assume(is_valid(body))  # hypothesis says so (unsatisfiable) if it finds none
    g = build_graph(body)
    filled = int((body != 0).sum())
    assert len(g.voxel_cells) == filled
    # every voxel has four distinct corners at its own lattice corners
    for (r, c), corners in zip(g.voxel_cells, g.voxel_corners):
        assert len(set(corners.tolist())) == 4
        expected = {(c, r), (c + 1, r), (c, r + 1), (c + 1, r + 1)}
        assert {tuple(g.node_cells[k]) for k in corners} == expected
    # every node is a corner of some voxel; never more than four nodes per voxel
    used = set(g.voxel_corners.ravel().tolist())
    assert used == set(range(g.num_nodes)) and g.num_nodes <= 4 * filled
    np.testing.assert_allclose(g.node_materials.sum(axis=1), 1.0)
    assert g.num_actuators == int(np.isin(body, (3, 4)).sum())
    np.testing.assert_array_equal(node_correspondence(g, g), np.arange(g.num_nodes))


@settings(max_examples=100, deadline=None)
@given(bodies, st.integers(0, 2**32 - 1))
def test_mutation_never_returns_an_invalid_or_seen_body(body, seed):
    assume(is_valid(body))
    child = mutate(body, np.random.default_rng(seed), mutation_rate=0.3, num_attempts=20)
    # no child within 20 attempts is allowed (a 1x1 body has none), but not for every body
    assume(child is not None)
    assert is_valid(child) and child.shape == body.shape
    assert body_hash(child) != body_hash(body)
