"""The viewer's geometry: a layout's walls and furniture as merged meshes, the robot's mesh,
and headings as quaternions. Pure numpy, cached per layout; the scene is put together in
:mod:`server.viewer`."""
from __future__ import annotations

import functools
import math

import numpy as np

from sim.layout import Layout, make_layout, rect

WALL_HEIGHT = 0.9
ROBOT_HEIGHT = 0.3


def _extrude(poly: np.ndarray, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """A convex polygon ``(m, 2)`` extruded from z0 to z1: vertices ``(2m, 3)``, faces ``(F, 3)``."""
    poly = np.asarray(poly, dtype=np.float64)
    x, y = poly[:, 0], poly[:, 1]
    if 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) < 0:  # make it counter-clockwise
        poly = poly[::-1]
    m = len(poly)
    verts = np.concatenate([np.c_[poly, np.full(m, z0)], np.c_[poly, np.full(m, z1)]])
    faces = [[m, m + i, m + i + 1] for i in range(1, m - 1)]  # top
    faces += [[0, i + 1, i] for i in range(1, m - 1)]  # bottom
    for i in range(m):
        j = (i + 1) % m
        faces += [[i, j, m + j], [i, m + j, m + i]]
    return verts, np.asarray(faces, dtype=np.uint32)


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


@functools.lru_cache(maxsize=8)
def cafe_meshes(layout_name: str) -> tuple[Layout, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The layout (seed 0, as rendered) and one merged mesh per kind: walls, tables, chairs ..."""
    layout = make_layout(layout_name, 0)
    kinds: dict[str, list] = {}
    for x1, y1, x2, y2 in np.asarray(layout.walls, dtype=np.float64):
        length = math.hypot(x2 - x1, y2 - y1)
        box = rect((x1 + x2) / 2, (y1 + y2) / 2, length + 0.1, 0.1, math.atan2(y2 - y1, x2 - x1))
        kinds.setdefault("wall", []).append(_extrude(box, 0.0, WALL_HEIGHT))
    for ob in layout.obstacles:
        height = min(ob.height, WALL_HEIGHT + 0.3)
        kinds.setdefault(ob.kind, []).append(_extrude(ob.polygon, 0.0, height))
    return layout, {k: _merge(v) for k, v in kinds.items()}


def _robot_mesh() -> tuple[np.ndarray, np.ndarray]:
    """A 0.5 m square robot with a nose at +x so the heading reads at a glance."""
    body = _extrude(rect(0.0, 0.0, 0.5, 0.5), 0.02, ROBOT_HEIGHT)
    nose = _extrude(rect(0.3, 0.0, 0.12, 0.22), 0.08, ROBOT_HEIGHT - 0.06)
    return _merge([body, nose])


def _quat_z(theta: np.ndarray) -> np.ndarray:
    """wxyz quaternions of rotations by ``theta`` about +z: ``(N,) -> (N, 4)``."""
    h = 0.5 * np.asarray(theta, dtype=np.float64)
    return np.stack([np.cos(h), np.zeros_like(h), np.zeros_like(h), np.sin(h)], axis=-1)
