"""Contacts and time to collision (SPEC §2's emergency stop and collisions, §4's t_social): the
commanded arc swept against the segments and the other agents, held turns, and collision
resolution. :class:`ContactsMixin` holds :class:`sim.env.NavEnv`'s contact methods; the segment tests
below them are stateless.
"""
from __future__ import annotations

import math

import numpy as np

from sim.bank import World
from sim.geometry import squares_overlap, squares_overlap_cs
from sim.world import CELL, MAX_RANGE, ROBOT_HALF
from sim.env_core import (SOCIAL_RANGE, SOCIAL_TAUS, STOP_TTC, T_SOCIAL_MAX, _BIN_COS, _BIN_SIN,
                          _OBSTACLE_TAUS, _SIGNS, _arc, _clip, _nonzero, _pair_offsets, _wrap)


class ContactsMixin:
    """The contact part of :class:`sim.env.NavEnv` (its state: poses, velocities, ``world``)."""

    def _ttc_agent_points(self, v: np.ndarray, om: np.ndarray, ego=None) -> np.ndarray:
        """First time (s) the commanded sweep puts a point of the other agents' part of the scan
        (``agent_scan``) inside the square; inf if none.

        SPEC §2's scan-point TTC, kept for the agents: it treats them as standing still, which
        t_social (their extrapolated motion) alone does not, and stops a robot that another one
        is about to turn or swerve into. Only scan points within reach are swept: in STOP_TTC the
        centre moves at most |v| STOP_TTC and the square reaches its half-diagonal further.
        """
        r = self.agent_scan  # (E, N, B)
        reach = np.minimum(np.abs(v) * STOP_TTC + ROBOT_HALF * math.sqrt(2), MAX_RANGE)
        mask = r < reach[..., None]
        e, n, b = _nonzero(mask)
        if len(e) == 0:
            return np.full((self.E, self.N), np.inf)
        taus = _OBSTACLE_TAUS  # (K,)
        K = len(taus)
        # The arc once per agent (``ego``: :func:`_arc` at SOCIAL_TAUS, whose first K are
        # these taus), then per candidate scan point.
        if ego is None:
            ego = _arc(v, om, SOCIAL_TAUS)
        a = e * self.N + n
        x, y, _, c, s = ego.reshape(5, -1, len(SOCIAL_TAUS))[:, :, :K].take(a, axis=1)
        rb = r[mask][:, None]
        dx, dy = rb * _BIN_COS[b][:, None] - x, rb * _BIN_SIN[b][:, None] - y
        inside = (np.abs(dx * c + dy * s) <= ROBOT_HALF) & (np.abs(-dx * s + dy * c) <= ROBOT_HALF)
        # First inside time (taus increase) per point, then the minimum over the agent's points.
        first = np.where(inside, taus, np.inf).min(axis=-1)
        per_bin = np.full(r.shape, np.inf)
        per_bin[mask] = first
        return per_bin.min(axis=-1)

    def _sweep_touches_static(self, v, ego, pos, th, cos_th, sin_th, clearance, stop) -> np.ndarray:
        """The obstacle part of the emergency stop: robots whose commanded square touches a wall
        or obstacle within STOP_TTC, by the exact pose test at the 0.1 s sweep samples: ``(E, N)``
        bool. Only robots not ``stop``ped already that can reach a segment within STOP_TTC are
        swept.

        It replaced a sweep against the 18 scan points, each standing at its bin's centre
        direction, up to 10 degrees from where the reading came from. That both missed table
        corners between two centres (robots crept into them: 3.4 collisions per agent per 500
        steps at one baseline w) and put a wall running beside the robot inside its square, so
        a robot within a few cm of a wall was stopped whatever it commanded, backing out too.
        """
        out = np.zeros((self.E, self.N), bool)
        e, i = _nonzero(~stop & (clearance < np.abs(v) * STOP_TTC + ROBOT_HALF * math.sqrt(2) + 1e-3))
        if len(e) == 0:
            return out
        K = len(_OBSTACLE_TAUS)
        x, y, dth = ego[0, e, i, :K], ego[1, e, i, :K], ego[2, e, i, :K]  # (C, K) robot frame
        c, s = cos_th[e, i][:, None], sin_th[e, i][:, None]
        px = pos[e, i, 0][:, None] + x * c - y * s
        py = pos[e, i, 1][:, None] + x * s + y * c
        # Per swept pose: off the grid it has crossed the boundary (hit); on it, only poses within
        # a half-diagonal of a segment (the cell clearance bound) get the exact test.
        w = self.world
        ee = np.repeat(e, K)
        lid = self.layout_id[ee]
        pts = np.stack([px.ravel(), py.ravel()], axis=1)
        clear, on_grid = self._clearance_bound(pts, w.origin[lid], w.nx[lid], w.ny[lid], w.cell_offset[lid])
        hit = ~on_grid
        test = np.flatnonzero(on_grid & (clear < ROBOT_HALF * math.sqrt(2) + 1e-3))
        if len(test):
            hit[test] = self._overlaps_static(ee[test], pts[test], (th[e, i][:, None] + dth).ravel()[test])
        out[e, i] = hit.reshape(len(e), K).any(axis=1)
        return out

    def _ttc_agents(self, v: np.ndarray, om: np.ndarray, d: np.ndarray, dist2: np.ndarray,
                    cos_th: np.ndarray, sin_th: np.ndarray, ego=None) -> np.ndarray:
        """t_social: first time the ego's commanded sweep meets another agent's extrapolated
        square (within SOCIAL_RANGE), capped at T_SOCIAL_MAX. ``d``, ``dist2``: pair offsets of
        the current poses (:func:`_pair_offsets`); ``cos_th``, ``sin_th`` of the headings."""
        E, N = self.E, self.N
        out = np.full((E, N), T_SOCIAL_MAX)
        near = dist2 < SOCIAL_RANGE * SOCIAL_RANGE
        e, i, j = _nonzero(near)
        if len(e) == 0:
            return out
        taus = SOCIAL_TAUS
        K = len(taus)
        # Arcs once per agent (commanded for the ego, current for the other) turned into the
        # world frame, then per pair.
        ego = _arc(v, om, taus) if ego is None else ego  # (5, E, N, K) ego frame
        oth = _arc(self.v, self.om, taus)  # other's own frame
        # In the world frame: (x c - y s, x s + y c) = x (c, c) + (y, x) (-s, s).
        ci = cos_th[..., None]
        s2 = sin_th[..., None] * _SIGNS  # (2, E, N, 1): -s, s
        ego_w = (ego[:2] * ci + ego[1::-1] * s2).reshape(2, -1, K)
        oth_w = (oth[:2] * ci + oth[1::-1] * s2).reshape(2, -1, K)
        pi, pj = e * N + i, e * N + j
        dd = d[near].T[..., None]  # (2, P, 1)
        rxy = dd + oth_w.take(pj, axis=1) - ego_w.take(pi, axis=1)  # (2, P, K)
        rx, ry = rxy
        # Circumscribed discs first: the exact square test runs only where they touch.
        close = rx * rx + ry * ry <= (2 * ROBOT_HALF * math.sqrt(2)) ** 2
        p, k = _nonzero(close)
        if len(p) == 0:
            return out
        a_i, a_j = pi[p], pj[p]
        fi, fj = a_i * K + k, a_j * K + k
        cai, sai = ego[3:].reshape(2, -1).take(fi, axis=1)
        caj, saj = oth[3:].reshape(2, -1).take(fj, axis=1)
        cth, sth = cos_th.reshape(-1), sin_th.reshape(-1)
        ci_, si_ = cth[a_i], sth[a_i]
        cj_, sj_ = cth[a_j], sth[a_j]
        c1 = ci_ * cai - si_ * sai
        s1 = si_ * cai + ci_ * sai
        c2 = cj_ * caj - sj_ * saj
        s2 = sj_ * caj + cj_ * saj
        hit = squares_overlap_cs(rx[p, k], ry[p, k], c1, s1, c2, s2, ROBOT_HALF)
        # taus increase: the first hit of every (ego, other) is the smallest tau among the hits.
        np.minimum.at(out.reshape(-1), a_i[hit], taus[k[hit]])
        return out

    def _resolve_collisions(self, old_pos, old_th, new_pos, new_th, static_hit):
        """Revert robots whose new pose overlaps a segment or another robot (in place).

        ``static_hit``: the robots whose new pose touches a segment (exact tests, see step).
        Only robots whose new square may reach a segment get that test. The bound is the exact
        clearance of the nearest table cell (1-Lipschitz), not the scan: 1-degree rays
        overestimate the distance to a wall seen end-on by several centimetres.
        Returns the collision flags and the pair offsets (:func:`_pair_offsets`) of the final
        ``new_pos``."""
        collision = static_hit.copy()
        for _ in range(self.N + 1):  # each pass can only revert more robots; N+1 passes suffice
            if collision.any():
                new_pos[collision] = old_pos[collision]
                new_th[collision] = old_th[collision]
            d, dist2 = _pair_offsets(new_pos)
            close = dist2 < (2 * ROBOT_HALF * math.sqrt(2)) ** 2
            e, i, j = _nonzero(close)
            if len(e) == 0:
                break
            ov = squares_overlap(d[e, i, j], new_th[e, j] - new_th[e, i], new_th[e, i], ROBOT_HALF - 1e-9)
            bad = np.zeros_like(collision)
            bad[e[ov], i[ov]] = True
            bad[e[ov], j[ov]] = True
            fresh = bad & ~collision
            if not fresh.any():
                # Both already at their old, mutually free poses.
                break
            collision |= bad
        return collision, d, dist2

    def _static_clearance(self, pos: np.ndarray) -> np.ndarray:
        """Lower bound ``(E, N)`` on the distance from ``pos (E, N, 2)`` to the nearest segment."""
        return self._clearance_bound(pos, *self._env_layout())[0]

    def _clearance_bound(self, pos, origin, nx, ny, cell_offset) -> tuple[np.ndarray, np.ndarray]:
        """Lower bound on the distance from ``pos (..., 2)`` to the nearest segment of its layout
        (whose ``origin``, ``nx``, ``ny``, ``cell_offset`` broadcast against ``pos[..., 0]``),
        from the nearest grid cell, and whether ``pos`` lies on the grid at all."""
        f = (pos - origin) / CELL
        ix, iy = np.floor(f[..., 0]).astype(np.int64), np.floor(f[..., 1]).astype(np.int64)
        on_grid = (ix >= 0) & (iy >= 0) & (ix < nx) & (iy < ny)
        ix, iy = _clip(ix, 0, nx - 1), _clip(iy, 0, ny - 1)
        off = np.hypot(f[..., 0] - ix - 0.5, f[..., 1] - iy - 0.5) * CELL
        return self.world.clearance[cell_offset + ix * ny + iy] - off, on_grid

    def _turn_blocked(self, new_th: np.ndarray, clearance: np.ndarray | None = None,
                      d: np.ndarray | None = None, dist2: np.ndarray | None = None) -> np.ndarray:
        """Robots whose square, turned in place to ``new_th``, would touch a segment or another
        robot (:meth:`_turn_blocked_by_robots`): ``(E, N)`` bool (exact tests, near candidates only).
        ``clearance``, ``d``, ``dist2``: of the current poses, computed here when not given."""
        if clearance is None:
            clearance = self._static_clearance(self.pos)
        if d is None:
            d, dist2 = _pair_offsets(self.pos)
        blocked = np.zeros((self.E, self.N), bool)
        turning = np.abs(_wrap(new_th - self.theta)) > 1e-12
        near = turning & (clearance < ROBOT_HALF * math.sqrt(2) + 0.02)
        if near.any():
            e, i = _nonzero(near)
            blocked[e, i] = self._overlaps_static(e, self.pos[e, i], new_th[e, i])
        return blocked | self._turn_blocked_by_robots(new_th, turning, d, dist2, held=blocked)

    def _turn_blocked_by_robots(self, new_th, turning, d, dist2, held=None) -> np.ndarray:
        """The robot part of :meth:`_turn_blocked`: turning robots whose square at ``new_th``
        would touch another robot's current square; and, of two neighbours whose turns are each
        free alone but meet when made together, the one with the higher index (the other turns:
        holding both would deadlock two robots that keep turning towards each other, and
        without the test both would be reverted as a collision). ``held``: robots whose turn is
        held already (by a wall); like those blocked here on their own, they keep their heading,
        so their neighbours are tested against that. A robot held only by this pairwise rule
        still counts as turning for its other neighbours: that can hold one more turn than
        needed for a step, never let two squares meet."""
        blocked = np.zeros((self.E, self.N), bool)
        close = dist2 < (2 * ROBOT_HALF * math.sqrt(2)) ** 2
        close &= turning[:, :, None]
        e, i, j = _nonzero(close)
        if len(e) == 0:
            return blocked
        dij, th_i = d[e, i, j], new_th[e, i]
        hit = squares_overlap(dij, self.theta[e, j] - th_i, th_i, ROBOT_HALF - 1e-9)
        blocked[e[hit], i[hit]] = True
        alone = blocked if held is None else blocked | held
        both = np.flatnonzero(~hit & (i > j) & turning[e, j] & ~alone[e, j])
        if len(both):
            meet = squares_overlap(dij[both], new_th[e[both], j[both]] - th_i[both], th_i[both], ROBOT_HALF - 1e-9)
            blocked[e[both[meet]], i[both[meet]]] = True
        return blocked

    def _overlaps_static(self, e: np.ndarray, pos: np.ndarray, th: np.ndarray) -> np.ndarray:
        """Exact test: does the square at ``pos (C, 2)``, ``th (C,)`` touch any segment of its layout?

        Only the segments listed for the grid cell of ``pos`` (:func:`_near_segments`) are
        tested; they include every segment that the square can touch at any heading.
        """
        w = self.world
        lid = self.layout_id[e]
        table, segs_ext, dims = _near_segments(w)
        cell = np.floor((pos - w.origin[lid]) / CELL)  # (C, 2) grid cell (ix, iy)
        dims = dims[lid]  # (C, 2): nx, ny
        if ((cell >= 0) & (cell < dims)).all():
            ij = cell.astype(np.int64)
            k = table[w.cell_offset[lid] + ij[:, 0] * dims[:, 1] + ij[:, 1]]  # (C, K)
            segs = segs_ext[lid[:, None], k]  # (C, K, 4)
        else:  # off the grid: every segment of the layout
            segs = w.segments[lid]  # (C, S, 4)
        c, s = np.cos(th)[:, None, None], np.sin(th)[:, None, None]
        # Segment endpoints in the robot frame: x = (ax, bx), y = (ay, by) -> p = (p0, p1).
        rel = segs - np.concatenate([pos, pos], axis=1)[:, None, :]
        x, y = rel[..., 0::2], rel[..., 1::2]
        px, py = x * c + y * s, -x * s + y * c
        hits = _segment_hits_box_xy(px[..., 0], py[..., 0], px[..., 1], py[..., 1], ROBOT_HALF)
        return hits.any(axis=1)


def _segment_hits_box(p0: np.ndarray, p1: np.ndarray, half: float) -> np.ndarray:
    """Do segments ``p0 -> p1`` (box frame, ``(..., 2)``) touch the axis-aligned box |x|,|y| <= half?

    Liang-Barsky clipping; NaN segments (padding) never hit.
    """
    return _segment_hits_box_xy(p0[..., 0], p0[..., 1], p1[..., 0], p1[..., 1], half)

def _segment_hits_box_xy(p0x, p0y, p1x, p1y, half: float) -> np.ndarray:
    """:func:`_segment_hits_box` on the coordinates ``p0 = (p0x, p0y)``, ``p1 = (p1x, p1y)``."""
    dx, dy = p1x - p0x, p1y - p0y
    if np.abs(dx).min(initial=np.inf) >= 1e-12 and np.abs(dy).min(initial=np.inf) >= 1e-12:
        # No segment parallel to a slab and none NaN (the usual case): each slab's entry and exit
        # parameters are the two ratios below, ordered by the direction; the same operations on
        # the same values as the general loop, so the same answers.
        rx1, rx2 = (p0x + half) / -dx, (half - p0x) / dx
        ry1, ry2 = (p0y + half) / -dy, (half - p0y) / dy
        px, py = dx > 0, dy > 0
        t0 = np.maximum(np.maximum(np.where(px, rx1, rx2), np.where(py, ry1, ry2)), 0.0)
        t1 = np.minimum(np.minimum(np.where(px, rx2, rx1), np.where(py, ry2, ry1)), 1.0)
        return t0 <= t1
    t0 = np.zeros(dx.shape)
    t1 = np.ones(dx.shape)
    ok = np.isfinite(dx) & np.isfinite(dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q in ((-dx, p0x + half), (dx, half - p0x),
                     (-dy, p0y + half), (dy, half - p0y)):
            par = np.abs(p) < 1e-12
            ok &= ~(par & (q < 0))
            r = q / np.where(par, 1.0, p)
            t0 = np.where(~par & (p < 0), np.maximum(t0, r), t0)
            t1 = np.where(~par & (p > 0), np.minimum(t1, r), t1)
    return ok & (t0 <= t1)

#: cells list the segments within this distance of their centre: the square's half-diagonal
#: (any heading), the cell's half-diagonal (anywhere in the cell) and a wide margin for rounding
NEAR_SEGMENT_RADIUS = ROBOT_HALF * math.sqrt(2) + CELL * math.sqrt(2) / 2 + 0.05

#: a segment far from everything: pads the near-segment lists (it never touches a robot)
_FAR_SEGMENT = np.array([1e6, 2e6, 1e6 + 1.0, 2e6 + 3.0])

def _near_segments(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per grid cell (indexed like ``world.scan``), the segments of its layout within
    NEAR_SEGMENT_RADIUS of the cell centre: ``table (cells, K)`` of indices into
    ``segments (L, S + 1, 4)``, ``world.segments`` with :data:`_FAR_SEGMENT` appended at index S,
    which pads the lists; and ``dims (L, 2)``, the layouts' grid sizes (nx, ny). Built on first
    use and kept on the world (it never changes)."""
    cached = world.__dict__.get("_near_segments_cache")
    if cached is not None and cached[0] is world.segments:
        return cached[1:]
    L, S = world.segments.shape[:2]
    segs_ext = np.concatenate([world.segments, np.broadcast_to(_FAR_SEGMENT, (L, 1, 4))], axis=1)
    cells, ks = [], []
    for lid, comp in enumerate(world.layouts):  # once per world, never per step
        nx, ny = int(world.nx[lid]), int(world.ny[lid])
        segs = world.segments[lid, : len(comp.segments)]
        # Candidate cells: those whose centre lies in a segment's box grown by the radius.
        lo = np.floor((np.minimum(segs[:, :2], segs[:, 2:]) - NEAR_SEGMENT_RADIUS - world.origin[lid]) / CELL - 0.5)
        hi = np.ceil((np.maximum(segs[:, :2], segs[:, 2:]) + NEAR_SEGMENT_RADIUS - world.origin[lid]) / CELL - 0.5)
        lo = np.maximum(lo, 0).astype(np.int64)
        hi = np.minimum(hi, [nx - 1, ny - 1]).astype(np.int64)
        w_, h_ = np.maximum(hi - lo + 1, 0).T
        n = w_ * h_
        seg = np.repeat(np.arange(len(segs)), n)
        local = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        ix, iy = lo[seg, 0] + local // h_[seg], lo[seg, 1] + local % h_[seg]
        centre = world.origin[lid] + (np.stack([ix, iy], axis=-1) + 0.5) * CELL
        a, b = segs[seg, :2], segs[seg, 2:]
        ab, ap = b - a, centre - a
        t = np.clip(np.sum(ap * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-12), 0.0, 1.0)
        near = np.linalg.norm(centre - (a + t[:, None] * ab), axis=-1) <= NEAR_SEGMENT_RADIUS
        cells.append(world.cell_offset[lid] + ix[near] * ny + iy[near])
        ks.append(seg[near])
    cells, ks = np.concatenate(cells), np.concatenate(ks)
    order = np.lexsort((ks, cells))
    cells, ks = cells[order], ks[order]
    slot = np.arange(len(cells)) - np.searchsorted(cells, cells)  # rank within the cell
    k_max = int(slot.max(initial=-1)) + 1 or 1
    table = np.full((len(world.scan), k_max), S, dtype=np.int32)
    table[cells, slot] = ks
    dims = np.stack([world.nx, world.ny], axis=-1).astype(np.int64)
    world.__dict__["_near_segments_cache"] = (world.segments, table, segs_ext, dims)
    return table, segs_ext, dims
