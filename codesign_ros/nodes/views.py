"""Standard messages for what a simulator shows: numeric matrices and robot geometry.

Matrices are std_msgs/Float32MultiArray with a filled layout (row-major, labelled dims), and a
scene is a visualization_msgs/MarkerArray with one TRIANGLE_LIST marker per simulator object:
two triangles per voxel, coloured by material, so RViz and Foxglove draw the robot as is.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Float32MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray

from ..morphology import FIXED, MATERIAL_RGBA

FRAME = "world"


def matrix(values: np.ndarray, labels: tuple[str, ...]) -> Float32MultiArray:
    """Pack ``values`` (any shape) row-major in a Float32MultiArray, a labelled dim per axis."""
    values = np.ascontiguousarray(values, dtype=np.float32)
    if values.ndim != len(labels):
        raise ValueError(f"{values.ndim}-d values need {values.ndim} labels, got {labels}")
    msg = Float32MultiArray()
    stride = values.size
    for label, size in zip(labels, values.shape):
        msg.layout.dim.append(MultiArrayDimension(label=label, size=int(size), stride=int(stride)))
        stride //= max(int(size), 1)
    msg.data = values.ravel().tolist()
    return msg


def from_matrix(msg: Float32MultiArray) -> np.ndarray:
    """Return the array a ``matrix`` message holds."""
    shape = tuple(d.size for d in msg.layout.dim)
    return np.asarray(msg.data, dtype=np.float32)[msg.layout.data_offset:].reshape(shape)


def stamp(sim_time_s: float) -> Time:
    ns = int(round(sim_time_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class SceneMarkers:
    """Builds MarkerArrays of a RobotEnv's scene; fixed objects (the ground) are built once."""

    def __init__(self):
        self._fixed: dict[str, Marker] = {}

    def __call__(self, scene, sim_time_s: float) -> MarkerArray:
        out = MarkerArray()
        t = stamp(sim_time_s)
        for i, (name, materials, polygons) in enumerate(scene):
            fixed = bool(np.all(materials == FIXED))
            marker = self._fixed.get(name) if fixed else None
            if marker is None:
                if fixed:  # never moves: neighbouring voxels of a row drawn as one quad
                    polygons = merge_rows(polygons)
                    materials = np.full(len(polygons), FIXED)
                marker = _triangles(name, i, materials, polygons)
                if fixed:
                    self._fixed[name] = marker
            marker.header.stamp = t
            out.markers.append(marker)
        return out


def merge_rows(polygons: np.ndarray) -> np.ndarray:
    """Merge axis-aligned voxel quads [V, 4, 2] (TL, TR, BR, BL) row by row.

    Each row's runs of touching voxels become one quad; the area covered is the same.
    """
    order = np.lexsort((polygons[:, 0, 0], np.round(polygons[:, 0, 1], 6)))
    merged: list[np.ndarray] = []
    for quad in polygons[order]:
        last = merged[-1] if merged else None
        if last is not None and abs(last[0, 1] - quad[0, 1]) < 1e-6 and \
                abs(last[1, 0] - quad[0, 0]) < 1e-6:
            last[1], last[2] = quad[1], quad[2]  # stretch the run's right edge
        else:
            merged.append(quad.copy())
    return np.asarray(merged).reshape(-1, 4, 2)


def _triangles(name: str, marker_id: int, materials: np.ndarray, polygons: np.ndarray) -> Marker:
    m = Marker()
    m.header.frame_id = FRAME
    m.ns, m.id = name, marker_id
    m.type, m.action = Marker.TRIANGLE_LIST, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.frame_locked = True
    for material, quad in zip(materials.tolist(), polygons.tolist()):
        color = ColorRGBA(**dict(zip("rgba", MATERIAL_RGBA.get(int(material), (1, 0, 1, 1)))))
        for k in (0, 1, 2, 0, 2, 3):  # TL TR BR, TL BR BL
            m.points.append(Point(x=quad[k][0], y=quad[k][1], z=0.0))
            m.colors.append(color)
    return m
