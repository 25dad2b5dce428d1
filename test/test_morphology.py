import numpy as np
import pytest

from codesign_ros.morphology import (
    MATERIAL_PROBS,
    InvalidBodyError,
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
