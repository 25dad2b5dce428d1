"""Voxel bodies: sampling, validity and mutation (the paper's MutateMorph).

A body is a 2-D integer array of EvoGym materials, row 0 at the top:

    0 empty   1 rigid   2 soft   3 horizontal actuator   4 vertical actuator

A valid body has at least one actuator and its non-empty voxels form one 4-connected piece (EvoGym
connects every pair of side-adjacent non-empty voxels). Sampling and mutation follow EvoGym's
``sample_robot`` / ``mutate``: materials are drawn with empty three times as likely as each other
type (probabilities 3/7, 1/7, 1/7, 1/7, 1/7).
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

EMPTY, RIGID, SOFT, H_ACT, V_ACT = 0, 1, 2, 3, 4
MATERIALS = (EMPTY, RIGID, SOFT, H_ACT, V_ACT)
MATERIAL_NAMES = ("empty", "rigid", "soft", "h_act", "v_act")
ACTUATORS = (H_ACT, V_ACT)
FIXED = 5  # EvoGym's material of fixed objects (the ground, platforms); never in a body
# RGBA of each material, as RViz (nodes/views.py) and Rerun (viz.py) draw it
MATERIAL_RGBA = {
    EMPTY: (0.0, 0.0, 0.0, 0.0), RIGID: (0.15, 0.15, 0.15, 1.0), SOFT: (0.75, 0.75, 0.75, 1.0),
    H_ACT: (0.99, 0.55, 0.20, 1.0), V_ACT: (0.30, 0.60, 0.90, 1.0), FIXED: (0.45, 0.38, 0.30, 1.0),
}
# EvoGym's draw distribution: uniform over 5 types, then the empty weight set to 0.6.
MATERIAL_PROBS = np.array([0.6, 0.2, 0.2, 0.2, 0.2]) / 1.4


class InvalidBodyError(ValueError):
    """A body array that EvoGym cannot simulate as one robot."""


def _as_body(body) -> np.ndarray:
    arr = np.asarray(body)
    if arr.ndim != 2 or arr.size == 0:
        raise InvalidBodyError(f"a body must be a non-empty 2-D array, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or not np.all(np.equal(np.mod(arr, 1), 0)):
        raise InvalidBodyError(f"a body must hold integer materials, got dtype {arr.dtype}")
    return arr.astype(np.int64)


def _is_connected(body: np.ndarray) -> bool:
    filled = np.argwhere(body != EMPTY)
    if len(filled) == 0:
        return False
    seen = {tuple(filled[0])}
    stack = [tuple(filled[0])]
    rows, cols = body.shape
    while stack:
        r, c = stack.pop()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < rows and 0 <= nc < cols and body[nr, nc] != EMPTY and (nr, nc) not in seen:
                seen.add((nr, nc))
                stack.append((nr, nc))
    return len(seen) == len(filled)


def validation_error(body) -> str | None:
    """Why ``body`` is not a valid robot, or None when it is."""
    try:
        arr = _as_body(body)
    except InvalidBodyError as exc:
        return str(exc)
    bad = set(np.unique(arr)) - set(MATERIALS)
    if bad:
        return f"unknown material(s) {sorted(int(b) for b in bad)}; materials are 0..4"
    if not np.isin(arr, ACTUATORS).any():
        return "the body has no actuator voxel (material 3 or 4)"
    if not _is_connected(arr):
        return "the body's voxels are not all connected through their sides"
    return None


def is_valid(body) -> bool:
    """Return True when EvoGym can simulate ``body`` as one actuated robot."""
    return validation_error(body) is None


def check_body(body) -> np.ndarray:
    """Return ``body`` as an int64 array, or raise InvalidBodyError saying what is wrong."""
    problem = validation_error(body)
    if problem is not None:
        raise InvalidBodyError(f"invalid body: {problem}")
    return _as_body(body)


def body_hash(body) -> str:
    """Return a stable, readable key for a body.

    The key is its shape and its materials row-major, e.g. '2x2:3011'.
    """
    arr = _as_body(body)
    return f"{arr.shape[0]}x{arr.shape[1]}:" + "".join(str(int(v)) for v in arr.ravel())


def body_from_hash(key: str) -> np.ndarray:
    """Inverse of body_hash."""
    try:
        shape, digits = key.split(":")
        rows, cols = (int(s) for s in shape.split("x"))
        arr = np.array([int(ch) for ch in digits], dtype=np.int64).reshape(rows, cols)
    except ValueError as exc:
        raise InvalidBodyError(f"not a body hash: {key!r}") from exc
    return arr


class Body:
    """A valid body, checked once where it enters (a config, a job, a file, a message).

    ``Body(x)`` checks ``x`` (InvalidBodyError says what is wrong) and ``Body.from_key`` reads a
    body_hash; after that the value travels as it is: everything that takes a body takes a
    Body without checking it again. ``array`` is the read-only int64 array, ``key`` its
    body_hash; NumPy reads a Body as its array.
    """

    __slots__ = ("array", "key")

    def __init__(self, body):
        if isinstance(body, Body):
            array, key = body.array, body.key
        else:
            array = check_body(body).copy()
            array.setflags(write=False)
            key = body_hash(array)
        object.__setattr__(self, "array", array)
        object.__setattr__(self, "key", key)

    @classmethod
    def from_key(cls, key: str) -> Body:
        """Return the body a body_hash names; InvalidBodyError for a bad key or body."""
        return cls(body_from_hash(key))

    def __setattr__(self, name, value):
        raise AttributeError("a Body does not change")

    @property
    def shape(self) -> tuple[int, int]:
        return self.array.shape

    def tolist(self) -> list[list[int]]:
        return self.array.tolist()

    def __getitem__(self, index):
        return self.array[index]

    def __array__(self, dtype=None, copy=None):
        return self.array.astype(dtype) if dtype is not None else self.array.copy()

    def __eq__(self, other) -> bool:
        return isinstance(other, Body) and other.key == self.key

    def __hash__(self) -> int:
        return hash(self.key)

    def __repr__(self) -> str:
        return f"Body({self.key!r})"

    def __reduce__(self):  # copy, deepcopy: by key
        return (Body.from_key, (self.key,))


def as_body(body) -> Body:
    """Return ``body`` if it is a Body, else check it once and make it one."""
    return body if isinstance(body, Body) else Body(body)


def random_body(shape: tuple[int, int] = (5, 5), rng: np.random.Generator | None = None,
                max_attempts: int = 100_000) -> np.ndarray:
    """Sample a valid body as EvoGym's ``sample_robot``: every voxel drawn independently."""
    rng = np.random.default_rng() if rng is None else rng
    rows, cols = int(shape[0]), int(shape[1])
    if rows < 1 or cols < 1:
        raise InvalidBodyError(f"body shape must be positive, got {shape}")
    for _ in range(max_attempts):
        body = rng.choice(len(MATERIALS), size=(rows, cols), p=MATERIAL_PROBS).astype(np.int64)
        if is_valid(body):
            return body
    raise RuntimeError(f"no valid body of shape {shape} in {max_attempts} samples")


def mutate(body, rng: np.random.Generator, mutation_rate: float = 0.1, num_attempts: int = 50,
           seen: Iterable[str] | None = None) -> np.ndarray | None:
    """MutateMorph: a valid child of ``body``, or None after ``num_attempts`` failures.

    Each voxel is redrawn with probability ``mutation_rate`` (the new material from
    MATERIAL_PROBS, so it may stay the same). A candidate is accepted when it is valid and its
    body_hash is not in ``seen`` (the bodies already created in this run, the parent included).
    Unlike EvoGym's GA, every attempt starts again from the parent instead of accumulating the
    rejected attempts' changes, so a child is always one mutation step away from its parent.
    """
    parent = as_body(body).array
    if not 0.0 < mutation_rate <= 1.0:
        raise ValueError(f"mutation_rate must be in (0, 1], got {mutation_rate}")
    seen_keys = set(seen) if seen is not None else {body_hash(parent)}
    for _ in range(num_attempts):
        redraw = rng.random(parent.shape) < mutation_rate
        fresh = rng.choice(len(MATERIALS), size=parent.shape, p=MATERIAL_PROBS)
        child = np.where(redraw, fresh, parent).astype(np.int64)
        if is_valid(child) and body_hash(child) not in seen_keys:
            return child
    return None
