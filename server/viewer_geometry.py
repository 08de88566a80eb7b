"""The viewer's geometry: a layout's walls and furniture as merged meshes, the robot's mesh,
headings as quaternions, and the camera that frames the scene. Pure numpy, cached per layout; the
scene is put together in :mod:`server.viewer_scene`."""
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


def view_direction(bounds: tuple[float, float, float, float], elevation_deg: float) -> np.ndarray:
    """The unit vector from the scene towards the camera, ``elevation_deg`` above the floor.

    The camera looks along a layout's longer side, so its shorter side runs across the screen:
    two cafes of 14 m x 10 m side by side are 23 m wide and 14 m deep on screen rather than
    31 m by 10 m, much nearer the shape of a landscape canvas. A layout wider than deep is seen
    from its -x side (+x leads away from the camera, -y to the right), any other from -y.
    """
    x0, y0, x1, y1 = bounds
    e = math.radians(elevation_deg)
    if x1 - x0 >= y1 - y0:
        return np.array([-math.cos(e), 0.0, math.sin(e)])
    return np.array([0.0, -math.cos(e), math.sin(e)])


def screen_axes(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, right and up of a camera looking along ``-direction`` with +z up (unit vectors)."""
    f = -np.asarray(direction, dtype=np.float64)
    f = f / np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    return f, r, np.cross(r, f)


def fit_camera(points: np.ndarray, direction: np.ndarray, fov: float, aspect: float,
               margins: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The closest camera position looking along ``-direction`` that shows every one of ``points``
    ``(n, 3)``, and the point of the floor (z = 0) it looks at.

    ``fov`` is the vertical field of view (radians), ``aspect`` the canvas's width / height,
    ``margins`` the shares of the canvas kept free at the top, right, bottom and left. With the
    orientation fixed, "point p is inside the frustum's right edge" is linear in the camera's
    position c: ``(p - c)·r <= k (p - c)·f``. Writing c = a r + b u + g f, each edge bounds a
    or b by an affine function of g, so the largest g (the nearest camera) has a closed form;
    a and b then take the middle of what is left (the spare room split between both edges).
    """
    f, r, u = screen_axes(direction)
    p = np.asarray(points, dtype=np.float64)
    t = math.tan(fov / 2)
    top, right, bottom, left = margins
    kt, kb = (1 - 2 * top) * t, (1 - 2 * bottom) * t
    kr, kl = (1 - 2 * right) * t * aspect, (1 - 2 * left) * t * aspect
    pr, pu, pf = p @ r, p @ u, p @ f
    r_lo, r_hi = np.max(pr - kr * pf), np.min(pr + kl * pf)  # a >= r_lo + kr g, a <= r_hi - kl g
    u_lo, u_hi = np.max(pu - kt * pf), np.min(pu + kb * pf)
    g = min((r_hi - r_lo) / (kr + kl), (u_hi - u_lo) / (kt + kb))
    a = 0.5 * ((r_lo + kr * g) + (r_hi - kl * g))
    b = 0.5 * ((u_lo + kt * g) + (u_hi - kb * g))
    position = a * r + b * u + g * f
    look_at = position + (-position[2] / f[2]) * f  # where the line of sight meets the floor
    return position, look_at

