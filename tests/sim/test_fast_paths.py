"""The step's fast paths give the very same bits as the plain formulations they replace.

``NavEnv.step`` culls candidates (near-segment lists per cell, segment-box groups), takes
branch-free shortcuts when no special case is present and wraps angles without the remainder;
each must agree exactly (``np.array_equal``) with the straightforward computation below.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.bank import World
from sim.env import (MAX_RANGE, ROBOT_HALF, NavEnv, SegmentBoxes, _near_segments, _ray_box,
                     _segment_hits_box, _wedge_min_range, _wrap, _wrap_large)


def _segment_hits_box_reference(p0, p1, half):
    """The general Liang-Barsky loop: one axis-parallel segment in the batch turns the shortcut off."""
    flat0, flat1 = p0.reshape(-1, 2), p1.reshape(-1, 2)
    guard0, guard1 = np.array([[10.0, 10.0]]), np.array([[11.0, 10.0]])  # horizontal, far away
    hits = _segment_hits_box(np.concatenate([flat0, guard0]), np.concatenate([flat1, guard1]), half)
    assert not hits[-1]
    return hits[:-1].reshape(p0.shape[:-1])


def _ray_box_reference(ox, oy, ux, uy, half):
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_x = np.where(np.abs(ux) > 1e-12, 1.0 / ux, np.inf)
        inv_y = np.where(np.abs(uy) > 1e-12, 1.0 / uy, np.inf)
        tx1, tx2 = (-half - ox) * inv_x, (half - ox) * inv_x
        ty1, ty2 = (-half - oy) * inv_y, (half - oy) * inv_y
        par_x, par_y = ~np.isfinite(inv_x), ~np.isfinite(inv_y)
        tx_lo = np.where(par_x, np.where(np.abs(ox) <= half, -np.inf, np.inf), np.minimum(tx1, tx2))
        tx_hi = np.where(par_x, np.where(np.abs(ox) <= half, np.inf, -np.inf), np.maximum(tx1, tx2))
        ty_lo = np.where(par_y, np.where(np.abs(oy) <= half, -np.inf, np.inf), np.minimum(ty1, ty2))
        ty_hi = np.where(par_y, np.where(np.abs(oy) <= half, np.inf, -np.inf), np.maximum(ty1, ty2))
    t_near, t_far = np.maximum(tx_lo, ty_lo), np.minimum(tx_hi, ty_hi)
    return np.where(t_far >= np.maximum(t_near, 0.0), np.maximum(t_near, 0.0), np.inf)


def _wedge_min_range_reference(origin, a0, width, lid, segments):
    """Every (wedge, segment) pair whose bounding boxes meet, no grouping."""
    out = np.full(len(origin), MAX_RANGE)
    reach = MAX_RANGE / math.cos(width / 2)
    c0, s0, c1, s1 = np.cos(a0), np.sin(a0), np.cos(a0 + width), np.sin(a0 + width)
    ox, oy = origin[:, 0], origin[:, 1]
    bx0 = np.minimum(0.0, reach * np.minimum(c0, c1)) + ox
    bx1 = np.maximum(0.0, reach * np.maximum(c0, c1)) + ox
    by0 = np.minimum(0.0, reach * np.minimum(s0, s1)) + oy
    by1 = np.maximum(0.0, reach * np.maximum(s0, s1)) + oy
    segs = segments[lid]
    x1, y1, x2, y2 = segs[..., 0], segs[..., 1], segs[..., 2], segs[..., 3]
    meet = ((np.minimum(x1, x2) <= bx1[:, None]) & (np.maximum(x1, x2) >= bx0[:, None])
            & (np.minimum(y1, y2) <= by1[:, None]) & (np.maximum(y1, y2) >= by0[:, None]))
    f, k = np.nonzero(meet)
    if len(f) == 0:
        return out
    seg = segs[f, k]
    ax, ay = seg[:, 0] - ox[f], seg[:, 1] - oy[f]
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    u0x, u0y, u1x, u1y = c0[f], s0[f], c1[f], s1[f]
    lo, hi = np.zeros(len(f)), np.ones(len(f))
    with np.errstate(divide="ignore", invalid="ignore"):
        for c, d in ((u0x * ay - u0y * ax, u0x * ey - u0y * ex), (ax * u1y - ay * u1x, ex * u1y - ey * u1x)):
            r = -c / d
            lo = np.where(d > 0, np.maximum(lo, r), lo)
            hi = np.where(d < 0, np.minimum(hi, r), hi)
            hi = np.where((d == 0) & (c < 0), -1.0, hi)
    t = np.clip(-(ax * ex + ay * ey) / np.maximum(ex * ex + ey * ey, 1e-12), lo, hi)
    dist = np.where(lo <= hi, np.hypot(ax + t * ex, ay + t * ey), MAX_RANGE)
    np.minimum.at(out, f, dist)
    return out


@pytest.fixture(scope="module")
def bank(cafe_world, maze_world, room_world) -> World:
    return World.from_compiled(cafe_world.layouts + maze_world.layouts + room_world.layouts)


def test_wrap_large_is_wrap_bit_for_bit():
    rng = np.random.default_rng(0)
    edges = np.array([-3 * math.pi, -math.pi, math.pi, 0.0, -0.0, 2 * math.pi, -2 * math.pi, 2.999 * math.pi])
    x = np.concatenate([edges, np.nextafter(edges, 10), np.nextafter(edges[1:], -10),
                        rng.uniform(-3 * math.pi, 3 * math.pi - 1e-9, 50_000)])
    for a in (x, x * 3.0, x[:100]):  # in range, out of range (general path), small
        w, f = _wrap(a), _wrap_large(a)
        assert np.array_equal(w, f) and np.array_equal(np.signbit(w), np.signbit(f))


def test_segment_and_ray_box_shortcuts_match_the_general_tests():
    rng = np.random.default_rng(1)
    p0, p1 = rng.uniform(-1, 1, (4000, 2)), rng.uniform(-1, 1, (4000, 2))
    assert np.array_equal(_segment_hits_box(p0, p1, ROBOT_HALF), _segment_hits_box_reference(p0, p1, ROBOT_HALF))
    p1[::7, 0] = p0[::7, 0]  # axis-parallel and NaN segments: the general branch
    p1[::11] = np.nan
    assert np.array_equal(_segment_hits_box(p0, p1, ROBOT_HALF), _segment_hits_box_reference(p0, p1, ROBOT_HALF))
    o = rng.uniform(-2, 2, (500, 2))
    a = rng.uniform(-math.pi, math.pi, (500, 12))
    u = (np.cos(a), np.sin(a))
    for ux, uy in (u, (np.where(a > 2.5, 0.0, u[0]), u[1])):
        args = (o[:, 0:1], o[:, 1:2], ux, uy, ROBOT_HALF)
        assert np.array_equal(_ray_box(*args), _ray_box_reference(*args))


def test_grouped_wedge_culling_gives_the_plain_result(bank):
    rng = np.random.default_rng(2)
    F = 3000
    lid = rng.integers(len(bank), size=F)
    lo, hi = bank.origin[lid], bank.origin[lid] + np.stack([bank.nx, bank.ny], -1)[lid] * 0.1
    origin = rng.uniform(lo, hi)
    a0 = rng.uniform(-2 * math.pi, math.pi, F)
    width = 2 * math.pi / 18
    ref = _wedge_min_range_reference(origin, a0, width, lid, bank.segments)
    boxes = SegmentBoxes.of(bank.segments)
    for sel in (slice(None), slice(0, 30)):  # many wedges (grouped culling), few (direct)
        got = _wedge_min_range(origin[sel], a0[sel], width, lid[sel], bank.segments, boxes)
        assert np.array_equal(got, ref[sel])
        one = lid[sel] == 0
        got = _wedge_min_range(origin[sel][one], a0[sel][one], width, lid[sel][one] * 0, bank.segments[:1])
        assert np.array_equal(got, ref[sel][one])
    assert (ref < MAX_RANGE).mean() > 0.5


def test_near_segment_lists_hold_every_segment_a_square_can_touch(bank):
    """The culled exact test against the full one, at random poses near walls and obstacles."""
    env = NavEnv(bank, n_envs=3, n_agents=1)
    rng = np.random.default_rng(3)
    table, segs_ext, dims = _near_segments(bank)
    assert table.shape[0] == len(bank.scan) and np.array_equal(dims, np.stack([bank.nx, bank.ny], -1))
    for _ in range(3):
        C = 4000
        e = rng.integers(3, size=C)
        lid = env.layout_id[e]
        lo = bank.origin[lid] - 0.2  # a little off the grid too: the full list
        hi = bank.origin[lid] + dims[lid] * 0.1 + 0.2
        pos, th = rng.uniform(lo, hi), rng.uniform(-math.pi, math.pi, C)
        culled = env._overlaps_static(e, pos, th)
        segs = bank.segments[lid]
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        ax, ay = segs[..., 0] - pos[:, 0:1], segs[..., 1] - pos[:, 1:2]
        bx, by = segs[..., 2] - pos[:, 0:1], segs[..., 3] - pos[:, 1:2]
        p0 = np.stack([ax * c + ay * s, -ax * s + ay * c], axis=-1)
        p1 = np.stack([bx * c + by * s, -bx * s + by * c], axis=-1)
        full = _segment_hits_box_reference(p0, p1, ROBOT_HALF).any(axis=1)
        assert full.any() and not full.all()
        assert np.array_equal(culled, full)
