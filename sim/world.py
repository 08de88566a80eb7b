"""Compile layouts into the lookup tables the batched simulator steps with.

Why tables: a 20-bin scan by ray casting against every segment costs ~10^5 flops per agent and
step; the simulator's budget is a few microseconds per agent-step. Everything static is
precomputed once per layout on a 0.1 m grid:

- ``scan``: for every grid cell and every start angle k (1 degree steps), the minimum range over
  the 20 rays at k, k+1, ..., k+19 degrees (exact ray/segment intersections, 3 m cap). A scan
  bin at any heading is then one bilinear lookup; 1-degree rays see a 5 cm pole at 2.5 m.
- ``clearance`` and ``free``: distance from each cell centre to the nearest segment, and the
  cells a robot centre may be spawned on or routed through (clearance >= 0.3 m: half the 0.5 m
  footprint plus a margin), restricted to the largest connected component.
- ``dist``/``ahead``: Dijkstra (scipy.sparse.csgraph) from every goal; ``ahead[g, n]`` is the
  node about 1.5 m further along the shortest path from node n to goal g: the next waypoint.

A :class:`World` concatenates several compiled layouts into flat arrays so that environments
with different layouts step together without a Python loop.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from sim.errors import LayoutError
from sim.geometry import point_segment_distance, points_in_polygon, ray_segment_ranges
from sim.layout import Layout

CELL = 0.1  #: grid resolution (m) of the scan table and the path graph
MAX_RANGE = 3.0  #: scan range cap (SPEC §3)
N_BINS = 18  #: 20-degree bins from -180 to 180 degrees
RAYS_PER_BIN = 20  #: 1-degree rays per bin in the static table
N_ANGLES = 360
ROBOT_HALF = 0.25  #: half side of the 0.5 m square footprint
FREE_CLEARANCE = 0.33  #: min clearance of a spawn / path cell centre
PATH_COMFORT = 0.8  #: clearance (m) beyond which a path cell costs its length only
PATH_WALL_COST = 3.0  #: extra cost factor of a path cell touching the free-space boundary
WAYPOINT_SPACING = 1.5  #: metres along the path between waypoints (issue: 1-2 m)
N_RANDOM_GOALS = 40  #: goals sampled on layouts that name none


@dataclass
class CompiledLayout:
    layout: Layout
    origin: np.ndarray  # (2,) world position of cell (0, 0)'s lower-left corner
    shape: tuple[int, int]  # (nx, ny)
    scan: np.ndarray  # (nx, ny, 360) float16 windowed-min ranges
    clearance: np.ndarray  # (nx, ny)
    free_nodes: np.ndarray  # (F,) flat cell indices of free, connected cells
    goal_nodes: np.ndarray  # (G,) flat cell indices
    goal_groups: tuple[np.ndarray, ...]
    ahead: np.ndarray  # (G, nx*ny) int32 flat cell index of the next waypoint, -1 if unreachable
    dist: np.ndarray  # (G, nx*ny) float32 path cost to the goal (metres, inflated near obstacles)
    segments: np.ndarray  # (S, 4)

    def cell_center(self, flat: np.ndarray) -> np.ndarray:
        ny = self.shape[1]
        ix, iy = np.divmod(np.asarray(flat), ny)
        return self.origin + (np.stack([ix, iy], axis=-1) + 0.5) * CELL


def _window_min(ranges: np.ndarray) -> np.ndarray:
    """``(P, 360)`` per-ray ranges -> ``(P, 360)`` min over rays k .. k+19 (circular)."""
    ext = np.concatenate([ranges, ranges[:, : RAYS_PER_BIN - 1]], axis=1)
    win = np.lib.stride_tricks.sliding_window_view(ext, RAYS_PER_BIN, axis=1)
    return win.min(axis=-1)[:, :N_ANGLES]


def _scan_table(centers: np.ndarray, valid: np.ndarray, segs: np.ndarray, shape) -> np.ndarray:
    """Windowed-min scan table for the cells flagged ``valid``; others stay 0."""
    ang = np.deg2rad(np.arange(N_ANGLES) + 0.5)  # ray k at k + 0.5 deg: bins are symmetric
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    table = np.zeros((shape[0] * shape[1], N_ANGLES), dtype=np.float16)
    idx = np.flatnonzero(valid)
    # Blocks of nearby cells share one culled segment list.
    block = 48
    order = idx[np.lexsort((centers[idx, 1], np.floor(centers[idx, 0] / 1.2)))]
    for start in range(0, len(order), block):
        cells = order[start:start + block]
        pts = centers[cells]
        mid = pts.mean(axis=0)
        radius = np.max(np.linalg.norm(pts - mid, axis=1)) + MAX_RANGE + 1e-6
        near = point_segment_distance(mid[None], segs)[0] <= radius
        ranges = ray_segment_ranges(pts, dirs, segs[near], MAX_RANGE)
        table[cells] = _window_min(ranges)
    return table.reshape(shape[0], shape[1], N_ANGLES)


def _grid_graph(free: np.ndarray, clearance: np.ndarray | None = None):
    """8-connected graph over free cells; weights are metres, inflated near obstacles so that
    shortest paths keep to the middle of aisles (a pure-pursuit follower then clears corners)."""
    nx, ny = free.shape
    flat = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, wts = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = free[max(0, -dx):nx - max(0, dx), max(0, -dy):ny - max(0, dy)]
        b = free[max(0, dx):nx - max(0, -dx) or None, max(0, dy):ny - max(0, -dy) or None]
        fa = flat[max(0, -dx):nx - max(0, dx), max(0, -dy):ny - max(0, dy)]
        fb = flat[max(0, dx):nx - max(0, -dx) or None, max(0, dy):ny - max(0, -dy) or None]
        ok = a & b
        # Diagonal moves must not cut a blocked corner.
        if dx and dy:
            c1 = free[max(0, dx):nx - max(0, -dx) or None, max(0, -dy):ny - max(0, dy)]
            c2 = free[max(0, -dx):nx - max(0, dx), max(0, dy):ny - max(0, -dy) or None]
            ok &= c1 & c2
        rows.append(fa[ok])
        cols.append(fb[ok])
        length = np.full(ok.sum(), CELL * math.hypot(dx, dy))
        if clearance is not None:
            c = np.minimum(clearance.ravel()[fa[ok]], clearance.ravel()[fb[ok]])
            length = length * (1.0 + PATH_WALL_COST * np.clip(1.0 - c / PATH_COMFORT, 0.0, 1.0))
        wts.append(length)
    r, c, w = (np.concatenate(x) for x in (rows, cols, wts))
    n = nx * ny
    return coo_matrix((np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(n, n)).tocsr()


def _ahead_table(dist: np.ndarray, pred: np.ndarray, ny: int) -> np.ndarray:
    """Node about WAYPOINT_SPACING metres (path length) further along each node's shortest path
    to each goal; the goal itself maps to itself."""
    G, n = dist.shape
    cur = np.broadcast_to(np.arange(n), (G, n)).copy()
    walked = np.zeros((G, n))
    rows = np.arange(G)[:, None]
    for _ in range(int(WAYPOINT_SPACING / CELL) + 2):
        nxt = pred[rows, cur]
        move = (nxt >= 0) & (walked < WAYPOINT_SPACING - 1e-9)
        if not move.any():
            break
        ax, ay = np.divmod(cur, ny)
        bx, by = np.divmod(np.where(move, nxt, cur), ny)
        step = CELL * np.hypot(ax - bx, ay - by)
        walked = walked + step
        cur = np.where(move, nxt, cur)
    cur[~np.isfinite(dist)] = -1
    return cur.astype(np.int32)


def compile_layout(layout: Layout) -> CompiledLayout:
    """Precompute scan, clearance and path tables for one layout (a few seconds)."""
    xmin, ymin, xmax, ymax = layout.bounds
    nx, ny = int(math.ceil((xmax - xmin) / CELL)), int(math.ceil((ymax - ymin) / CELL))
    origin = np.array([xmin, ymin], dtype=np.float64)
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    centers = origin + (np.stack([ix.ravel(), iy.ravel()], axis=1) + 0.5) * CELL
    segs = layout.segments()
    clearance = point_segment_distance(centers, segs).min(axis=1)
    inside = np.zeros(len(centers), bool)
    for ob in layout.obstacles:
        inside |= points_in_polygon(centers, ob.polygon)
    clearance[inside] = 0.0
    free = clearance >= FREE_CLEARANCE
    graph = _grid_graph(free.reshape(nx, ny), clearance.reshape(nx, ny))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels[free], minlength=labels.max() + 1)
    main = labels == np.argmax(sizes)
    free &= main
    free_nodes = np.flatnonzero(free)
    if len(free_nodes) == 0:
        raise LayoutError(f"layout {layout.name}:{layout.seed} has no free space for a robot")

    if layout.goals is not None:
        g = np.asarray(layout.goals, dtype=np.float64)
        d = np.linalg.norm(centers[free_nodes][None] - g[:, None], axis=-1)
        goal_nodes = free_nodes[np.argmin(d, axis=1)]
        groups = tuple(layout.goal_groups) or (np.arange(len(goal_nodes)),)
    else:
        rng = np.random.default_rng(layout.seed + 7919)
        roomy = free_nodes[clearance[free_nodes] >= 0.5]
        pool = roomy if len(roomy) >= N_RANDOM_GOALS else free_nodes
        goal_nodes = rng.choice(pool, size=min(N_RANDOM_GOALS, len(pool)), replace=False)
        groups = (np.arange(len(goal_nodes)),)
    dist, pred = dijkstra(graph, directed=False, indices=goal_nodes, return_predecessors=True)
    ahead = _ahead_table(dist, pred, ny)

    valid = (clearance >= 0.05) & ~inside
    scan = _scan_table(centers, valid, segs, (nx, ny))
    return CompiledLayout(layout, origin, (nx, ny), scan, clearance.reshape(nx, ny), free_nodes,
                          goal_nodes.astype(np.int64), groups, ahead, dist.astype(np.float32), segs)
