"""The simulated lidar of SPEC §3: the 18-bin scan of every agent, against the static segments
(a precomputed table, refined exactly where its cells disagree) and against the other agents'
squares. :class:`ScanMixin` holds :class:`sim.env.NavEnv`'s scan methods; the geometry below them
(ray-box slabs, segment boxes for culling, the exact wedge range) is stateless.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.world import CELL, MAX_RANGE, N_ANGLES, N_BINS, ROBOT_HALF
from sim.env_core import (SCAN_EXACT_SPREAD, _BIN_START, _CORNER_X, _CORNER_Y, _RAY_OFFSETS, _clip, _nonzero,
                          _pair_offsets, _stack_last, _wrap_large)


class ScanMixin:
    """The scan part of :class:`sim.env.NavEnv` (its state: ``pos``, ``theta``, ``world``, ``layout_id``)."""

    def _scan(self, envs: np.ndarray | None = None, pair=None) -> np.ndarray:
        """Noise-free 18-bin scan: static table lookup (bilinear) min'ed with other agents.
        ``pair``: :func:`_pair_offsets` of the current poses (all envs), if known."""
        w = self.world
        if envs is None:  # every environment: the arrays themselves (only read here)
            envs = slice(None)
            pos, th = self.pos, self.theta
            origin, nx, ny, cell_offset = self._env_layout()  # (E, 1, 2), (E, 1) ...
        else:
            envs = np.asarray(envs)
            lid = self.layout_id[envs][:, None]  # (e, 1)
            pos, th = self.pos[envs], self.theta[envs]
            origin, nx, ny, cell_offset = w.origin[lid], w.nx[lid], w.ny[lid], w.cell_offset[lid]
        f = (pos - origin) / CELL - 0.5  # (e, N, 2)
        i0 = _clip(np.floor(f[..., 0]).astype(np.int64), 0, nx - 2)
        j0 = _clip(np.floor(f[..., 1]).astype(np.int64), 0, ny - 2)
        tx = _clip(f[..., 0] - i0, 0.0, 1.0)[..., None]
        ty = _clip(f[..., 1] - j0, 0.0, 1.0)[..., None]
        # First 1-degree ray of each bin: heading - 180 deg + 20 deg per bin, rounded, mod 360.
        k = (np.floor(np.rad2deg(th) + 0.5).astype(np.int64) % N_ANGLES)[..., None] + _BIN_START
        k -= N_ANGLES * (k >= N_ANGLES)
        # Flat indices into the (cells, 360) table: one take per corner is much cheaper than
        # two-dimensional fancy indexing.
        base = (cell_offset + i0 * ny + j0)[..., None] * N_ANGLES + k  # (e, N, B)
        step_x = ny[..., None] * N_ANGLES
        # The four corners (i0, j0), (i0 + 1, j0), (i0, j0 + 1), (i0 + 1, j0 + 1) in one take.
        corners = step_x * _CORNER_X + _CORNER_Y  # (4, e, 1, 1)
        s00, s10, s01, s11 = w.scan.reshape(-1).take(base + corners).astype(np.float64)
        lo_y = s00 + (s10 - s00) * tx
        scan = lo_y + (s01 + (s11 - s01) * tx - lo_y) * ty
        # Where the four cells disagree, an obstacle edge crosses the bin's border between them
        # and the blend is meaningless (a wall corner 0.3 m ahead can read 2 m): those few bins
        # get the exact minimum over the wedge instead.
        lo = np.minimum(np.minimum(s00, s10), np.minimum(s01, s11))
        hi = np.maximum(np.maximum(s00, s10), np.maximum(s01, s11))
        fe, fi, fb = _nonzero(hi - lo > SCAN_EXACT_SPREAD)
        if len(fe):
            a0 = th[fe, fi] - math.pi + fb * (2 * math.pi / N_BINS)
            if getattr(self, "_boxes", None) is None or self._boxes.source is not w.segments:
                self._boxes = SegmentBoxes.of(w.segments)
            scan[fe, fi, fb] = _wedge_min_range(pos[fe, fi], a0, 2 * math.pi / N_BINS,
                                                self.layout_id[envs][fe], w.segments, self._boxes)
        # The agents' part alone is kept too: the emergency stop sweeps it (_ttc_agent_points).
        agents = self._scan_agents(envs, np.full(scan.shape, MAX_RANGE), pair)
        self.agent_scan[envs] = agents
        return np.minimum(scan, agents)

    def _scan_agents(self, envs: np.ndarray, scan: np.ndarray, pair=None) -> np.ndarray:
        """Min the scan with rays at the other agents' squares (only pairs within range)."""
        pos, th = (self.pos, self.theta) if isinstance(envs, slice) else (self.pos[envs], self.theta[envs])
        d, dist2 = _pair_offsets(pos) if pair is None else pair
        dist = np.sqrt(dist2)
        reach = MAX_RANGE + ROBOT_HALF * math.sqrt(2)
        near = dist < reach
        e, i, j = _nonzero(near)
        if len(e) == 0:
            return scan
        dd, r = d[near], dist[near]
        bearing = np.arctan2(dd[:, 1], dd[:, 0])
        half = np.arcsin(np.minimum(1.0, ROBOT_HALF * math.sqrt(2) / np.maximum(r, 1e-6)))
        ang = bearing[:, None] + half[:, None] * _RAY_OFFSETS  # (P, R) world angles
        # Ray from observer i in the frame of square j.
        a_j = e * self.N + j
        cj, sj = np.cos(th).reshape(-1)[a_j][:, None], np.sin(th).reshape(-1)[a_j][:, None]
        ox, oy = -dd[:, 0:1], -dd[:, 1:2]  # observer relative to j
        lox, loy = ox * cj + oy * sj, -ox * sj + oy * cj
        ux, uy = np.cos(ang), np.sin(ang)
        lux, luy = ux * cj + uy * sj, -ux * sj + uy * cj
        t_hit = _ray_box(lox, loy, lux, luy, ROBOT_HALF)
        rel = _wrap_large(ang - th[e, i][:, None])
        b = _clip(((rel + math.pi) / (2 * math.pi / N_BINS)).astype(np.int64), 0, N_BINS - 1)
        flat = scan.reshape(-1)
        idx = ((e[:, None] * self.N + i[:, None]) * N_BINS + b)
        np.minimum.at(flat, idx.ravel(), np.minimum(t_hit, MAX_RANGE).ravel())
        return flat.reshape(scan.shape)


def _ray_box(ox, oy, ux, uy, half):
    """Slab test: distance along rays (origin o, direction u, box frame) to the box; inf if missed."""
    if np.abs(ux).min(initial=np.inf) > 1e-12 and np.abs(uy).min(initial=np.inf) > 1e-12:
        # No ray parallel to a slab (the usual case): the general branch below without the
        # special cases, the same operations on the same values.
        inv_x, inv_y = 1.0 / ux, 1.0 / uy
        tx1, tx2 = (-half - ox) * inv_x, (half - ox) * inv_x
        ty1, ty2 = (-half - oy) * inv_y, (half - oy) * inv_y
        t_near = np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2))
        t_far = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
        t0 = np.maximum(t_near, 0.0)
        return np.where(t_far >= t0, t0, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x = np.where(np.abs(ux) > 1e-12, 1.0 / ux, np.inf)
        inv_y = np.where(np.abs(uy) > 1e-12, 1.0 / uy, np.inf)
        tx1, tx2 = (-half - ox) * inv_x, (half - ox) * inv_x
        ty1, ty2 = (-half - oy) * inv_y, (half - oy) * inv_y
        # Rays parallel to a slab: inside it is (-inf, inf), outside empty.
        par_x = ~np.isfinite(inv_x)
        tx_lo = np.where(par_x, np.where(np.abs(ox) <= half, -np.inf, np.inf), np.minimum(tx1, tx2))
        tx_hi = np.where(par_x, np.where(np.abs(ox) <= half, np.inf, -np.inf), np.maximum(tx1, tx2))
        par_y = ~np.isfinite(inv_y)
        ty_lo = np.where(par_y, np.where(np.abs(oy) <= half, -np.inf, np.inf), np.minimum(ty1, ty2))
        ty_hi = np.where(par_y, np.where(np.abs(oy) <= half, np.inf, -np.inf), np.maximum(ty1, ty2))
    t_near = np.maximum(tx_lo, ty_lo)
    t_far = np.minimum(tx_hi, ty_hi)
    ok = (t_far >= np.maximum(t_near, 0.0))
    return np.where(ok, np.maximum(t_near, 0.0), np.inf)

SEGMENT_GROUP = 8  #: consecutive segments per bounding-box group (culling in _wedge_min_range)

_WEDGE_DIRECT_PAIRS = 20_000  #: below this many (wedge, segment) tests, skip the groups

@dataclass
class SegmentBoxes:
    """Axis-aligned boxes of a world's segments ``(L, S, 4)`` for culling, stored as
    ``(lo_x, -hi_x, lo_y, -hi_y)`` so that "boxes meet" is four ``<=`` tests against
    ``(hi_x', -lo_x', hi_y', -lo_y')`` of the other box (negation is exact).

    ``member``: ``(L * S' / SEGMENT_GROUP, SEGMENT_GROUP, 4)``, S' = S padded with NaN to whole
    groups; ``group``: ``(L, S' / SEGMENT_GROUP, 4)``, the union of its SEGMENT_GROUP consecutive
    members' boxes (NaN for groups of padding only, which meet nothing)."""

    source: np.ndarray
    member: np.ndarray
    group: np.ndarray
    tile_columns: np.ndarray  #: ``arange(4 n) % 4``, n = max(groups, SEGMENT_GROUP, S'): tiles (F, 4) rows

    @classmethod
    def of(cls, segments: np.ndarray) -> "SegmentBoxes":
        L, S = segments.shape[:2]
        n = -(-S // SEGMENT_GROUP) * SEGMENT_GROUP
        segs = np.full((L, n, 4), np.nan)
        segs[:, :S] = segments
        x1, y1, x2, y2 = segs[..., 0], segs[..., 1], segs[..., 2], segs[..., 3]
        box = np.stack([np.minimum(x1, x2), -np.maximum(x1, x2), np.minimum(y1, y2), -np.maximum(y1, y2)],
                       axis=-1).reshape(L, n // SEGMENT_GROUP, SEGMENT_GROUP, 4)
        group = np.fmin.reduce(box, axis=2)  # (L, groups, 4): min of lo and of -hi
        member = box.reshape(-1, SEGMENT_GROUP, 4)
        tile = np.arange(4 * max(group.shape[1], SEGMENT_GROUP, n)) % 4
        return cls(segments, member, group, tile)

_ALL4 = np.frombuffer(np.ones(4, bool).tobytes(), np.uint32)[0]

def _all4(b: np.ndarray) -> np.ndarray:
    """``b.all(axis=-1)`` for a C-contiguous bool array whose last axis has length 4 (one compare
    of each 4-byte row, much cheaper than a reduction over a short axis)."""
    return np.ascontiguousarray(b).view(np.uint32)[..., 0] == _ALL4

def _wedge_min_range(origin: np.ndarray, a0: np.ndarray, width: float, lid: np.ndarray,
                     segments: np.ndarray, boxes: SegmentBoxes | None = None) -> np.ndarray:
    """Exact scan bins: for wedges from ``origin (F, 2)`` spanning angles ``a0 .. a0 + width``
    (``width`` < pi), the distance to the nearest point inside the wedge of the segments
    ``segments[lid] (F, S, 4)``, capped at MAX_RANGE. NaN segments (padding) never count.

    Only (wedge, segment) pairs whose bounding boxes meet are evaluated: the wedge's box is that
    of the triangle (origin, origin + R u0, origin + R u1), R = MAX_RANGE / cos(width / 2),
    which contains the wedge's sector.
    """
    out = np.full(len(origin), MAX_RANGE)
    if len(origin) == 0:
        return out
    reach = MAX_RANGE / math.cos(width / 2)
    F = len(origin)
    edges = np.concatenate([a0[None], (a0 + width)[None]])  # (2, F): u0, u1
    cos_e, sin_e = np.cos(edges), np.sin(edges)
    cs = np.concatenate([cos_e[None], sin_e[None]])  # (x|y, u0|u1, F)
    lo_b = np.minimum(0.0, reach * np.minimum(cs[:, 0], cs[:, 1])) + origin.T  # (bx0, by0)
    hi_b = np.maximum(0.0, reach * np.maximum(cs[:, 0], cs[:, 1])) + origin.T  # (bx1, by1)
    one = len(segments) == 1
    if boxes is None or boxes.source is not segments:
        boxes = SegmentBoxes.of(segments)
    # (wedge, segment) pairs whose boxes meet; NaN padding compares False. With many wedges,
    # groups of segments whose joint box misses the wedge's are skipped first: the same pairs,
    # found with fewer tests. The wedges' bounds (bx1, -bx0, by1, -by0) are repeated along rows
    # so that each test is one long compare.
    n_groups = boxes.group.shape[1]
    b4 = _stack_last([hi_b, -lo_b]).transpose(1, 0, 2).reshape(F, 4)
    n_seg = n_groups * SEGMENT_GROUP
    if F * n_seg <= _WEDGE_DIRECT_PAIRS:  # few wedges: every segment, no grouping
        bound = b4.take(boxes.tile_columns[: 4 * n_seg], axis=1)
        mb = boxes.member.reshape(len(boxes.group), -1)  # (L, 4 S')
        f, k = _nonzero(_all4(((mb[0] if one else mb[lid]) <= bound).reshape(F, n_seg, 4)))
        if len(f) == 0:
            return out
    else:
        bound = b4.take(boxes.tile_columns[: 4 * max(n_groups, SEGMENT_GROUP)], axis=1)  # np.tile
        gb = boxes.group.reshape(len(boxes.group), 1, -1)[0] if one else boxes.group.reshape(len(boxes.group), -1)[lid]
        fg, g = _nonzero(_all4((gb <= bound[:, : 4 * n_groups]).reshape(F, n_groups, 4)))
        if len(fg) == 0:
            return out
        rows = g if one else lid[fg] * n_groups + g
        cand = boxes.member.take(rows, axis=0) <= bound[:, : 4 * SEGMENT_GROUP].take(fg, axis=0).reshape(-1, SEGMENT_GROUP, 4)
        c, m = _nonzero(_all4(cand))
        if len(c) == 0:
            return out
        f, k = fg[c], g[c] * SEGMENT_GROUP + m
    seg = segments[0].take(k, axis=0) if one else segments[lid[f], k]  # (P, 4)
    # q = a + t e along the segment, relative to the origin: rows (ax, ay), (ex, ey).
    seg = seg.T  # (4, P)
    ae = np.empty((2, 2, len(f)))  # (a | e, x | y, P)
    np.subtract(seg[:2], origin.T.take(f, axis=1), out=ae[0])
    np.subtract(seg[2:], seg[:2], out=ae[1])
    # Rows u0x, u1y and u0y, u1x of the pairs' wedges.
    U = np.concatenate([cos_e[:1], sin_e[1:], sin_e[:1], cos_e[1:]]).take(f, axis=1)
    A, B = U[:2], U[2:]
    with np.errstate(divide="ignore", invalid="ignore"):
        # Inside the wedge: left of u0 (cross(u0, q) >= 0) and right of u1 (cross(q, u1) >= 0);
        # each is c + t d >= 0 along the segment: c = (u0x ay - u0y ax, ax u1y - ay u1x) from a,
        # d likewise from e (cd[0] = c, cd[1] = d; column 0: u0, column 1: u1).
        cd = A * ae[:, ::-1] - B * ae
        c_, d_ = cd
        r = -c_ / d_
        # t >= each r where d > 0, t <= each r where d < 0, within [0, 1]; a constraint with
        # d == 0 and c < 0 holds nowhere (hi = -1: empty, whatever else hi would be).
        lo_r = np.where(d_ > 0, r, -np.inf)
        hi_r = np.where(d_ < 0, r, np.inf)
        lo = np.maximum(np.maximum(lo_r[0], lo_r[1]), 0.0)
        hi = np.minimum(np.minimum(hi_r[0], hi_r[1]), 1.0)
        flat = d_ == 0
        if flat.any():
            never = flat & (c_ < 0)
            hi = np.where(never[0] | never[1], -1.0, hi)
    dot, ee = ae[0] * ae[1], ae[1] * ae[1]
    t = _clip(-(dot[0] + dot[1]) / np.maximum(ee[0] + ee[1], 1e-12), lo, hi)
    q = ae[0] + t * ae[1]
    dist = np.where(lo <= hi, np.hypot(q[0], q[1]), MAX_RANGE)
    np.minimum.at(out, f, dist)
    return out
