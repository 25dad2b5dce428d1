import numpy as np
import pytest

from codesign_ros.morphology import (
    MATERIAL_PROBS,
    Body,
    InvalidBodyError,
    as_body,
    body_from_hash,
    body_hash,
    check_body,
    is_valid,
    mutate,
    random_body,
)


def test_random_bodies_are_valid_and_have_the_requested_shape(rng):
    for shape in [(5, 5), (3, 4), (1, 2)]:
        for _ in range(50):
            body = random_body(shape, rng)
            assert body.shape == shape
            assert is_valid(body)


def test_material_draws_make_empty_three_times_as_likely_as_each_other_type():
    np.testing.assert_allclose(MATERIAL_PROBS, np.array([3, 1, 1, 1, 1]) / 7)


@pytest.mark.parametrize("body, why", [
    ([[0, 0], [0, 0]], "no actuator"),
    ([[1, 2], [2, 1]], "no actuator"),
    ([[3, 0], [0, 3]], "not all connected"),
    ([[3, 7]], "unknown material"),
    ([3, 3], "2-D"),
    ([[3.5, 1]], "integer"),
])
def test_invalid_bodies_are_rejected_with_the_reason(body, why):
    assert not is_valid(body)
    with pytest.raises(InvalidBodyError, match=why):
        check_body(body)


def test_mutation_gives_valid_unseen_children_close_to_the_parent(rng):
    parent = random_body((5, 5), rng)
    seen = {body_hash(parent)}
    for _ in range(100):
        child = mutate(parent, rng, 0.1, 50, seen=seen)
        assert child is not None and is_valid(child)
        assert body_hash(child) not in seen
        assert (child != parent).sum() <= 12  # about 2.5 voxels change on average
        seen.add(body_hash(child))


def test_mutation_rejects_every_body_already_seen(rng):
    parent = np.array([[3, 3]])
    # all valid 1x2 bodies: at least one actuator and both voxels non-empty, or one alone
    seen = set()
    for a in range(5):
        for b in range(5):
            body = np.array([[a, b]])
            if is_valid(body):
                seen.add(body_hash(body))
    assert mutate(parent, rng, 0.5, 50, seen=seen) is None


def test_body_hash_round_trips_and_distinguishes_shapes():
    body = np.array([[3, 0, 1], [2, 4, 4]])
    assert np.array_equal(body_from_hash(body_hash(body)), body)
    assert body_hash(np.array([[3, 3]])) != body_hash(np.array([[3], [3]]))


def test_a_body_is_checked_once_and_then_travels_as_one_value(rng, monkeypatch):
    import copy

    from codesign_ros import morphology
    raw = random_body((4, 4), rng)
    body = Body(raw)
    assert body.key == body_hash(raw) and body.shape == (4, 4)
    np.testing.assert_array_equal(np.asarray(body), raw)
    with pytest.raises(ValueError):
        body.array[0, 0] = 1  # read-only: a checked body cannot turn invalid
    with pytest.raises(AttributeError):
        body.key = "1x1:3"
    raw[0, 0] = 9  # nor through the array it was made from
    assert Body.from_key(body.key) == body and hash(Body.from_key(body.key)) == hash(body)
    assert copy.deepcopy(body) == body and copy.copy(body) == body
    with pytest.raises(InvalidBodyError, match="no actuator"):
        Body([[1, 2]])
    with pytest.raises(InvalidBodyError, match="not a body hash"):
        Body.from_key("4x4:12")
    # a Body is not checked again: as_body, build_graph, RobotEnv and the policies take it as is
    from codesign_ros.envs import RobotEnv
    from codesign_ros.graph import build_graph
    from codesign_ros.policies import make_actor_critic

    def no_second_check(_):
        raise AssertionError("a Body was checked again")
    monkeypatch.setattr(morphology, "validation_error", no_second_check)
    assert as_body(body) is body
    build_graph(body)
    make_actor_critic("gat-local", body, "Walker-v0", seed=0)
    RobotEnv("Walker-v0", body).close()
