"""BuildGraph: a robot's body as a graph over its point masses.

Nodes are the robot's point masses in the simulator's own order. EvoGym's ObjectCreator walks the
voxels row-major from the top row and gives each voxel four corners, in the order top-left,
top-right, bottom-left, bottom-right. A corner reuses a point already made by a connected
neighbour processed earlier (for top-left: the top neighbour's bottom-left, then the left
neighbour's top-right, then the top-left diagonal neighbour's bottom-right, the last found
winning), otherwise it creates a new point. ``build_graph`` replays that walk, so node i here is
point i of the simulated robot (the tests check this against the live simulator).

Lattice coordinates: a corner's cell is (x, y) = (column, row) of the voxel grid's corner
lattice, y counting down from the top, so voxel (row r, col c) has corners (c, r), (c+1, r),
(c, r+1), (c+1, r+1). In world units a point of the undeformed body sits at
(x, rows - y) * VOXEL_SIZE relative to the body's bottom-left corner.

Edges: the sides of every voxel (top, bottom, left, right), deduplicated, in both directions:
``edge_index`` is [2, E] with row 0 the source j and row 1 the target i (PyG's convention).
Edge features are e_ji = p_j - p_i (the source's offset from the target) of the current
positions p, shape [E, 2].
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .morphology import ACTUATORS, EMPTY, MATERIALS, as_body

VOXEL_SIZE = 0.1  # EvoGym's BenchmarkBase scales voxel units by this

TL, TR, BL, BR = 0, 1, 2, 3
_CORNER_OFFSETS = ((0, 0), (1, 0), (0, 1), (1, 1))  # (dx, dy) on the lattice, y down


@dataclass(frozen=True)
class BodyGraph:
    """The graph of one body. N point masses, E directed edges, A actuators, V voxels.

    body:            [rows, cols] materials
    node_cells:      [N, 2] int lattice (x, y) of each point mass, simulator order
    voxel_cells:     [V, 2] int (row, col) of each non-empty voxel, row-major
    voxel_corners:   [V, 4] int node index of each voxel's TL, TR, BL, BR corner
    edge_index:      [2, E] int (source, target)
    actuator_cells:  [A, 2] int (row, col) of each actuator voxel, in action order
    actuator_voxels: [A] int index into voxel_cells
    node_materials:  [N, 5] float, fraction of each material among the voxels using the node
    node_keys:       N hashable keys used to match nodes across bodies (see node_correspondence)
    """

    body: np.ndarray
    node_cells: np.ndarray
    voxel_cells: np.ndarray
    voxel_corners: np.ndarray
    edge_index: np.ndarray
    actuator_cells: np.ndarray
    actuator_voxels: np.ndarray
    node_materials: np.ndarray
    node_keys: tuple = field(repr=False)

    @property
    def num_nodes(self) -> int:
        return int(self.node_cells.shape[0])

    @property
    def num_edges(self) -> int:
        return int(self.edge_index.shape[1])

    @property
    def num_actuators(self) -> int:
        return int(self.actuator_cells.shape[0])

    def rest_positions(self) -> np.ndarray:
        """[N, 2] world positions of the undeformed body, its bottom-left corner at the origin."""
        rows = self.body.shape[0]
        x = self.node_cells[:, 0].astype(np.float64)
        y = (rows - self.node_cells[:, 1]).astype(np.float64)
        return np.stack([x, y], axis=1) * VOXEL_SIZE

    def edge_features(self, positions: np.ndarray) -> np.ndarray:
        """(dx, dy) = p_source - p_target for every edge. positions [..., N, 2] -> [..., E, 2]."""
        src, dst = self.edge_index
        return positions[..., src, :] - positions[..., dst, :]


def _neighbours(body: np.ndarray):
    """Side-connectivity flags as EvoGym sets them from its full connectivity."""
    rows, cols = body.shape
    filled = body != EMPTY

    def has(r, c):
        return 0 <= r < rows and 0 <= c < cols and filled[r, c]

    return has


def _walk(body: np.ndarray):
    """Walk over the filled cells of any structure as ObjectCreator does.

    The walk gives the point masses' lattice corners in simulator order, and each filled cell's
    four corner points (TL, TR, BL, BR).
    """
    rows, cols = body.shape
    has = _neighbours(body)
    corners: dict[tuple[int, int], list[int | None]] = {}
    node_cells: list[tuple[int, int]] = []
    voxel_cells, voxel_corners = [], []

    def new_point(r, c, slot):
        dx, dy = _CORNER_OFFSETS[slot]
        node_cells.append((c + dx, r + dy))
        return len(node_cells) - 1

    def point_of(r, c, slot):
        existing = corners.get((r, c))
        return None if existing is None else existing[slot]

    for r in range(rows):
        for c in range(cols):
            if body[r, c] == EMPTY:
                continue
            top, bot, left, right = has(r - 1, c), has(r + 1, c), has(r, c - 1), has(r, c + 1)
            # Diagonal neighbours count only when reachable through a connected side neighbour.
            top_left = (top and has(r - 1, c - 1)) or (left and has(r - 1, c - 1))
            top_right = (top and has(r - 1, c + 1)) or (right and has(r - 1, c + 1))
            bot_left = (bot and has(r + 1, c - 1)) or (left and has(r + 1, c - 1))
            bot_right = (bot and has(r + 1, c + 1)) or (right and has(r + 1, c + 1))
            candidates = {
                TL: [(top, (r - 1, c), BL), (left, (r, c - 1), TR),
                     (top_left, (r - 1, c - 1), BR)],
                TR: [(top, (r - 1, c), BR), (right, (r, c + 1), TL),
                     (top_right, (r - 1, c + 1), BL)],
                BL: [(bot, (r + 1, c), TL), (left, (r, c - 1), BR),
                     (bot_left, (r + 1, c - 1), TR)],
                BR: [(bot, (r + 1, c), TR), (right, (r, c + 1), BL),
                     (bot_right, (r + 1, c + 1), TL)],
            }
            mine: list[int | None] = [None, None, None, None]
            corners[(r, c)] = mine
            for slot in (TL, TR, BL, BR):
                for linked, cell, their_slot in candidates[slot]:
                    if linked:
                        p = point_of(*cell, their_slot)
                        if p is not None:
                            mine[slot] = p
                if mine[slot] is None:
                    mine[slot] = new_point(r, c, slot)
            voxel_cells.append((r, c))
            voxel_corners.append(list(mine))

    return node_cells, voxel_cells, np.asarray(voxel_corners, dtype=np.int64).reshape(-1, 4)


def object_voxels(structure) -> tuple[np.ndarray, np.ndarray]:
    """Return the voxels of any simulator object's structure (the ground and boxes included).

    They are (materials [V], corner point indices [V, 4] as TL, TR, BL, BR), in the order the
    simulator numbers its points.
    """
    structure = np.asarray(structure)
    _, cells, corners = _walk(structure)
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    return structure[cells[:, 0], cells[:, 1]], corners


def build_graph(body) -> BodyGraph:
    """BuildGraph: the point-mass graph of ``body`` in simulator order (see module docstring)."""
    body = as_body(body).array
    node_cells, voxel_cells, voxel_corners_arr = _walk(body)

    sides = set()
    for tl, tr, bl, br in voxel_corners_arr:
        for a, b in ((tl, tr), (bl, br), (tl, bl), (tr, br)):
            sides.add((min(a, b), max(a, b)))
    sides_arr = np.array(sorted(sides), dtype=np.int64).reshape(-1, 2)
    edge_index = np.concatenate([sides_arr.T, sides_arr[:, ::-1].T], axis=1)

    n = len(node_cells)
    materials = np.zeros((n, len(MATERIALS)))
    for (r, c), vc in zip(voxel_cells, voxel_corners_arr):
        materials[vc, body[r, c]] += 1.0
    materials /= materials.sum(axis=1, keepdims=True)

    voxel_cells_arr = np.asarray(voxel_cells, dtype=np.int64)
    is_act = np.isin(body[voxel_cells_arr[:, 0], voxel_cells_arr[:, 1]], ACTUATORS)
    actuator_voxels = np.flatnonzero(is_act)

    # Two point masses can sit on one lattice corner (diagonal-only contact); their rank among
    # the points on that corner, in simulator order, tells them apart.
    rank: dict[tuple[int, int], int] = {}
    keys = []
    for cell in node_cells:
        keys.append((cell, rank.get(cell, 0)))
        rank[cell] = rank.get(cell, 0) + 1

    return BodyGraph(
        body=body,
        node_cells=np.asarray(node_cells, dtype=np.int64),
        voxel_cells=voxel_cells_arr,
        voxel_corners=voxel_corners_arr,
        edge_index=edge_index,
        actuator_cells=voxel_cells_arr[actuator_voxels],
        actuator_voxels=actuator_voxels,
        node_materials=materials,
        node_keys=tuple(keys),
    )


def _graph(g) -> BodyGraph:
    return g if isinstance(g, BodyGraph) else build_graph(g)


def node_correspondence(child, parent) -> np.ndarray:
    """For each child node, the parent node at the same lattice corner, or -1. Shape [N_child].

    ``child`` and ``parent`` are bodies or their BodyGraphs. Both bodies share one voxel grid
    (same shape, same origin), so grid position identifies a sensor across a mutation. Where
    several points share a corner, the k-th matches the k-th.
    """
    child, parent = _graph(child), _graph(parent)
    lookup = {key: i for i, key in enumerate(parent.node_keys)}
    return np.array([lookup.get(key, -1) for key in child.node_keys], dtype=np.int64)


def actuator_correspondence(child, parent) -> np.ndarray:
    """Return, for each child actuator, the parent actuator in the same voxel cell, or -1.

    Shape [A_child].
    """
    child, parent = _graph(child), _graph(parent)
    lookup = {tuple(cell): i for i, cell in enumerate(parent.actuator_cells.tolist())}
    return np.array([lookup.get(tuple(cell), -1) for cell in child.actuator_cells.tolist()],
                    dtype=np.int64)
