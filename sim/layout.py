"""Static worlds: walls and obstacle polygons, each layout deterministic from its seed.

A :class:`Layout` is pure geometry: wall segments, obstacle polygons (tables, chairs, boxes,
cylinders as polygons), candidate goals and the room bounds. :mod:`sim.world` compiles it into
the lookup tables the simulator steps with.

Layouts (SPEC §6, §9 and issue 2):

- ``cafe``: the study environment, 14 m x 10 m, entrance, counter, 9 tables with chairs;
  goals alternate between the counter and the tables (drink delivery).
- ``structured``: walls forming rooms and corridors; ``unstructured``: scattered boxes and
  cylinders in an open hall; ``mixed``: both (the Table III evaluation environments).
- ``maze``: procedural grid mazes for training; size, loops and clutter vary with the seed.
- ``room``: procedural rooms with furniture-like clutter for training, so that a cafe is in
  distribution without ever training on the evaluation layouts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.errors import LayoutError


@dataclass(frozen=True)
class Obstacle:
    """A closed polygon ``(m, 2)`` (counter-clockwise) with a kind, for drawing and 3D."""

    kind: str  # table, chair, counter, box, cylinder, pillar, door
    polygon: np.ndarray
    height: float = 0.75


@dataclass(frozen=True)
class Layout:
    """Geometry of one world.

    Attributes:
        name, seed: what made it; ``make_layout(name, seed)`` rebuilds it exactly (for a
            training layout built with ``growth`` > 1, ``make_layout(name, seed, growth)``).
        bounds: ``(xmin, ymin, xmax, ymax)`` of the walkable area (metres).
        walls: ``(K, 4)`` wall segments ``x1, y1, x2, y2``.
        obstacles: polygons inside the area.
        goals: ``(G, 2)`` candidate goals; ``None`` lets the compiler sample free points.
        goal_groups: index arrays into ``goals``; goal sequences cycle through the groups
            (cafe: counter, then a table, then the counter ...).
    """

    name: str
    seed: int
    bounds: tuple[float, float, float, float]
    walls: np.ndarray
    obstacles: tuple[Obstacle, ...] = ()
    goals: np.ndarray | None = None
    goal_groups: tuple[np.ndarray, ...] = field(default=())

    def segments(self) -> np.ndarray:
        """All walls and obstacle edges as one ``(S, 4)`` float array."""
        parts = [np.asarray(self.walls, dtype=np.float64).reshape(-1, 4)]
        for ob in self.obstacles:
            p = ob.polygon
            parts.append(np.concatenate([p, np.roll(p, -1, axis=0)], axis=1))
        return np.concatenate(parts, axis=0)


# ---------------------------------------------------------------- primitive shapes

def rect(cx: float, cy: float, w: float, h: float, angle: float = 0.0) -> np.ndarray:
    """Rectangle polygon centred at (cx, cy), size w x h, rotated by ``angle``."""
    hw, hh = w / 2, h / 2
    pts = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
    c, s = math.cos(angle), math.sin(angle)
    return pts @ np.array([[c, s], [-s, c]]) + (cx, cy)


def circle(cx: float, cy: float, r: float, sides: int = 12) -> np.ndarray:
    """Regular polygon approximating a circle (a cylinder's footprint)."""
    a = np.linspace(0, 2 * math.pi, sides, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)


def box_walls(x0: float, y0: float, x1: float, y1: float, doors=()) -> list[tuple]:
    """Four walls of a rectangle; ``doors`` are ``(side, start, end)`` gaps, side in 'bltr'."""
    sides = {"b": (x0, y0, x1, y0), "t": (x0, y1, x1, y1), "l": (x0, y0, x0, y1), "r": (x1, y0, x1, y1)}
    segs: list[tuple] = []
    for key, (ax, ay, bx, by) in sides.items():
        gaps = sorted((s, e) for side, s, e in doors if side == key)
        horizontal = ay == by
        lo, hi = (ax, bx) if horizontal else (ay, by)
        cur = lo
        for s, e in gaps + [(hi, hi)]:
            if s > cur:
                segs.append((cur, ay, s, ay) if horizontal else (ax, cur, ax, s))
            cur = max(cur, e)
    return segs


def entrance_door(x0: float, x1: float) -> Obstacle:
    """A closed door in a gap ``x0 .. x1`` of the bottom wall (y = 0), 6 cm thick.

    The simulated world ends at the walls: an open gap would let robots drive out into space
    with no walls, scan table or path graph.
    """
    return Obstacle("door", rect((x0 + x1) / 2, 0.0, x1 - x0, 0.06), 2.0)


def _segs(lines) -> np.ndarray:
    return np.asarray(lines, dtype=np.float64).reshape(-1, 4)


# ---------------------------------------------------------------- cafe

def cafe(seed: int = 0) -> Layout:
    """The study's cafe: 14 m x 10 m, entrance at the bottom, counter at the right.

    Nine tables in a 3 x 3 grid (columns 3.2 m apart, rows 2.8 m apart), each with chairs at its
    left and right and, chosen by the seed, sometimes one at the aisle side, so aisles are
    1.2-2 m wide. The seed also jitters tables by up to 10 cm and picks round or square tops.
    """
    rng = np.random.default_rng(seed)
    W, H = 14.0, 10.0
    walls = box_walls(0, 0, W, H, doors=[("b", 6.0, 7.4)])
    obstacles: list[Obstacle] = [entrance_door(6.0, 7.4), Obstacle("counter", rect(12.9, 5.5, 0.8, 5.0), 1.05)]
    goals: list[tuple[float, float]] = []
    counter_goals = [(11.9, 3.6), (11.9, 5.5), (11.9, 7.4)]
    for col, cx in enumerate((2.3, 5.5, 8.7)):
        for row, cy in enumerate((2.1, 5.0, 7.9)):
            cx_j, cy_j = cx + rng.uniform(-0.1, 0.1), cy + rng.uniform(-0.1, 0.1)
            if rng.random() < 0.5:
                top = rect(cx_j, cy_j, 0.9, 0.9)
            else:
                top = circle(cx_j, cy_j, 0.45, sides=12)
            obstacles.append(Obstacle("table", top, 0.75))
            for dx in (-0.72, 0.72):
                obstacles.append(Obstacle("chair", rect(cx_j + dx, cy_j, 0.42, 0.42), 0.45))
            if rng.random() < 0.35:
                dy = 0.72 if row < 2 else -0.72
                obstacles.append(Obstacle("chair", rect(cx_j, cy_j + dy, 0.42, 0.42), 0.45))
                goals.append((cx_j, cy_j - np.sign(dy) * 1.0))
            else:
                goals.append((cx_j, cy_j + (1.0 if row < 2 else -1.0)))
    goals = counter_goals + goals
    groups = (np.arange(len(counter_goals)), np.arange(len(counter_goals), len(goals)))
    return Layout("cafe", seed, (0.0, 0.0, W, H), _segs(walls), tuple(obstacles),
                  np.array(goals), groups)


# ---------------------------------------------------------------- evaluation environments

def _rooms_and_corridor(x0: float, x1: float, H: float) -> list[tuple]:
    """Rooms above and below a horizontal corridor between x0 and x1, each with a door."""
    segs: list[tuple] = []
    cy0, cy1 = H / 2 - 1.0, H / 2 + 1.0  # 2 m corridor
    n_rooms = max(1, int(round((x1 - x0) / 4.0)))
    xs = np.linspace(x0, x1, n_rooms + 1)
    for y in (cy0, cy1):
        for a, b in zip(xs[:-1], xs[1:]):
            mid = (a + b) / 2
            segs += [(a, y, mid - 0.65, y), (mid + 0.65, y, b, y)]
    for x in xs[1:-1]:
        segs += [(x, 0.0, x, cy0), (x, cy1, x, H)]
    return segs


def structured(seed: int = 0) -> Layout:
    """Walls forming rooms on both sides of a 2 m corridor (16 m x 12 m hall)."""
    W, H = 16.0, 12.0
    walls = box_walls(0, 0, W, H) + _rooms_and_corridor(0.0, W, H)
    rng = np.random.default_rng(seed)
    obstacles = []
    # A pillar per room keeps the rooms from being empty boxes.
    for cx in (2.0, 6.0, 10.0, 14.0):
        for cy in (2.4, 9.6):
            obstacles.append(Obstacle("pillar", rect(cx + rng.uniform(-0.5, 0.5), cy, 0.5, 0.5), 1.5))
    return Layout("structured", seed, (0.0, 0.0, W, H), _segs(walls), tuple(obstacles))


def _scatter(rng: np.random.Generator, region, count: int, keep_out=(), gap: float = 1.1):
    """Boxes and cylinders placed with at least ``gap`` metres between their discs."""
    x0, y0, x1, y1 = region
    placed: list[tuple[float, float, float]] = list(keep_out)
    obstacles: list[Obstacle] = []
    tries = 0
    while len(obstacles) < count and tries < 5000:
        tries += 1
        r = rng.uniform(0.15, 0.5)
        cx, cy = rng.uniform(x0 + r + gap, x1 - r - gap), rng.uniform(y0 + r + gap, y1 - r - gap)
        if any(math.hypot(cx - px, cy - py) < r + pr + gap for px, py, pr in placed):
            continue
        placed.append((cx, cy, r))
        if rng.random() < 0.5:
            obstacles.append(Obstacle("cylinder", circle(cx, cy, r), 1.0))
        else:
            side = r * math.sqrt(2)
            obstacles.append(Obstacle("box", rect(cx, cy, side, side, rng.uniform(0, math.pi)), 0.8))
    return obstacles


def unstructured(seed: int = 0) -> Layout:
    """An open 16 m x 12 m hall with ~24 scattered boxes and cylinders."""
    W, H = 16.0, 12.0
    rng = np.random.default_rng(1000 + seed)
    obstacles = _scatter(rng, (0, 0, W, H), 24)
    return Layout("unstructured", seed, (0.0, 0.0, W, H), _segs(box_walls(0, 0, W, H)), tuple(obstacles))


def mixed(seed: int = 0) -> Layout:
    """Rooms and a corridor on the left half, scattered obstacles on the right (16 m x 12 m)."""
    W, H = 16.0, 12.0
    walls = box_walls(0, 0, W, H) + _rooms_and_corridor(0.0, 8.0, H) + [(8.0, 0.0, 8.0, 4.0), (8.0, 8.0, 8.0, H)]
    rng = np.random.default_rng(2000 + seed)
    obstacles = _scatter(rng, (8.0, 0, W, H), 12)
    return Layout("mixed", seed, (0.0, 0.0, W, H), _segs(walls), tuple(obstacles))


# ---------------------------------------------------------------- procedural training worlds

def maze(seed: int, growth: float = 1.0) -> Layout:
    """A grid maze (randomised depth-first carving) with extra openings and some clutter.

    The seed sets the grid (3-6 x 3-5 cells of 2.2-3 m), how many extra walls are knocked out
    (loops), and how many small boxes stand in the corridors. ``growth`` > 1 raises the upper end
    of the grid to ``round(6 * growth) x round(5 * growth)`` cells, so every seed draws anew; 1
    keeps every seed's maze as it was.
    """
    check_growth(growth)
    rng = np.random.default_rng(seed)
    nx = int(rng.integers(3, round(6 * growth) + 1))
    ny = int(rng.integers(3, round(5 * growth) + 1))
    cell = float(rng.uniform(2.2, 3.0))
    W, H = nx * cell, ny * cell
    # Walls between cells: right[i, j] between (i, j) and (i+1, j); up[i, j] between (i, j) and (i, j+1).
    right = np.ones((nx, ny), bool)
    up = np.ones((nx, ny), bool)
    seen = np.zeros((nx, ny), bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:  # layout generation, not the step loop
        i, j = stack[-1]
        nbrs = [(i + di, j + dj) for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + di < nx and 0 <= j + dj < ny and not seen[i + di, j + dj]]
        if not nbrs:
            stack.pop()
            continue
        a, b = nbrs[rng.integers(len(nbrs))]
        if a != i:
            right[min(a, i), j] = False
        else:
            up[i, min(b, j)] = False
        seen[a, b] = True
        stack.append((a, b))
    openness = rng.uniform(0.1, 0.5)
    right[rng.random((nx, ny)) < openness] = False
    up[rng.random((nx, ny)) < openness] = False
    segs = box_walls(0, 0, W, H)
    door = 1.3  # a knocked-out wall keeps stubs at both ends, so openings are door-like
    for i in range(nx - 1):
        for j in range(ny):
            x = (i + 1) * cell
            if right[i, j]:
                segs.append((x, j * cell, x, (j + 1) * cell))
            elif rng.random() < 0.5:
                m = (j + 0.5) * cell
                segs += [(x, j * cell, x, m - door / 2), (x, m + door / 2, x, (j + 1) * cell)]
    for i in range(nx):
        for j in range(ny - 1):
            y = (j + 1) * cell
            if up[i, j]:
                segs.append((i * cell, y, (i + 1) * cell, y))
            elif rng.random() < 0.5:
                m = (i + 0.5) * cell
                segs += [(i * cell, y, m - door / 2, y), (m + door / 2, y, (i + 1) * cell, y)]
    obstacles = []
    for _ in range(int(rng.integers(0, nx * ny // 2 + 1))):
        ci, cj = rng.integers(nx), rng.integers(ny)
        cx = (ci + 0.5) * cell + rng.uniform(-0.3, 0.3)
        cy = (cj + 0.5) * cell + rng.uniform(-0.3, 0.3)
        if rng.random() < 0.5:
            obstacles.append(Obstacle("box", rect(cx, cy, 0.35, 0.35, rng.uniform(0, math.pi)), 0.6))
        else:
            obstacles.append(Obstacle("cylinder", circle(cx, cy, 0.15), 1.0))
    return Layout("maze", seed, (0.0, 0.0, W, H), _segs(segs), tuple(obstacles))


def room(seed: int, growth: float = 1.0) -> Layout:
    """A furnished room for training: random size, tables with chairs, a counter-like block.

    The room is 8-15 x 7-11 m; ``growth`` > 1 raises the upper ends by that factor (every seed
    draws anew) and furnishes a larger room in proportion to its area (1 keeps every seed's room
    as it was).
    """
    check_growth(growth)
    rng = np.random.default_rng(10_000 + seed)
    W, H = float(rng.uniform(8, 15 * growth)), float(rng.uniform(7, 11 * growth))
    door_x = float(rng.uniform(1.0, W - 2.5))
    walls = box_walls(0, 0, W, H, doors=[("b", door_x, door_x + 1.3)])
    obstacles: list[Obstacle] = [entrance_door(door_x, door_x + 1.3)]
    placed: list[tuple[float, float, float]] = [(door_x + 0.65, 0.0, 1.2)]
    if rng.random() < 0.7:
        length = float(rng.uniform(2.0, 4.0))
        cy = float(rng.uniform(length / 2 + 0.8, H - length / 2 - 0.8))
        obstacles.append(Obstacle("counter", rect(W - 1.0, cy, 0.8, length), 1.05))
        placed.append((W - 1.0, cy, length / 2 + 0.6))
    n_tables = int(rng.integers(4, 12))
    n_tables = int(round(n_tables * max(1.0, W * H / (15 * 11))))
    for _ in range(n_tables):
        for _try in range(40):
            cx, cy = rng.uniform(1.4, W - 1.4), rng.uniform(1.4, H - 1.4)
            if all(math.hypot(cx - px, cy - py) > pr + 1.0 + rng.uniform(1.2, 2.0) for px, py, pr in placed):
                break
        else:
            continue
        placed.append((cx, cy, 1.0))
        size = float(rng.uniform(0.6, 1.0))
        top = rect(cx, cy, size, size) if rng.random() < 0.5 else circle(cx, cy, size / 2)
        obstacles.append(Obstacle("table", top, 0.75))
        for k in range(4):
            if rng.random() < 0.6:
                a = k * math.pi / 2
                d = size / 2 + 0.27
                obstacles.append(Obstacle("chair", rect(cx + d * math.cos(a), cy + d * math.sin(a), 0.42, 0.42), 0.45))
    return Layout("room", seed, (0.0, 0.0, W, H), _segs(walls), tuple(obstacles))


#: largest layout growth: the compiled scan tables take about 72 kB per m², so a pool of 64
#: layouts at growth 1.6 is already about 3 GB (area, and memory, grow with its square)
MAX_GROWTH = 2.0


def check_growth(growth: float) -> None:
    """Raise :class:`LayoutError` unless ``growth`` is a finite number in [1, MAX_GROWTH]."""
    if not (np.isfinite(growth) and 1.0 <= growth <= MAX_GROWTH):
        raise LayoutError(f"layout growth must be a finite number in [1, {MAX_GROWTH:g}], got {growth!r}")


EVALUATION_LAYOUTS = ("structured", "unstructured", "mixed", "cafe")
_BUILDERS = {"cafe": cafe, "structured": structured, "unstructured": unstructured,
             "mixed": mixed, "maze": maze, "room": room}
LAYOUT_NAMES = tuple(_BUILDERS)


def make_layout(name: str, seed: int = 0, growth: float = 1.0) -> Layout:
    """Build a layout by name; raises :class:`LayoutError` for an unknown name.

    ``growth`` enlarges the procedural training layouts (``maze``, ``room``) and must stay 1 for
    the fixed ones.
    """
    try:
        builder = _BUILDERS[name]
    except KeyError:
        raise LayoutError(f"unknown layout {name!r}; choose one of {', '.join(_BUILDERS)}") from None
    if name in ("maze", "room"):
        return builder(int(seed), growth)
    if growth != 1.0:
        raise LayoutError(f"layout {name!r} has a fixed size; growth applies only to maze and room")
    return builder(int(seed))
