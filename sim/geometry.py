"""Vectorised 2D geometry on segments ``(..., 4)`` = ``x1, y1, x2, y2``."""
from __future__ import annotations

import numpy as np


def point_segment_distance(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance from each point ``(P, 2)`` to each segment ``(S, 4)``: ``(P, S)``."""
    a, b = segs[None, :, :2], segs[None, :, 2:]
    ab = b - a
    ap = points[:, None, :] - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), 1e-12)
    t = np.clip(np.sum(ap * ab, axis=-1) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


def points_in_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd rule: which of ``points (P, 2)`` lie inside ``polygon (m, 2)``."""
    x, y = points[:, 0:1], points[:, 1:2]
    x1, y1 = polygon[None, :, 0], polygon[None, :, 1]
    x2, y2 = np.roll(x1, -1, axis=1), np.roll(y1, -1, axis=1)
    crosses = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    return (np.sum(crosses & (x < x_at), axis=1) % 2) == 1


def ray_segment_ranges(origins: np.ndarray, dirs: np.ndarray, segs: np.ndarray, max_range: float) -> np.ndarray:
    """Range along each ray to the nearest segment, capped at ``max_range``.

    Args:
        origins: ``(P, 2)`` ray origins; dirs: ``(A, 2)`` unit directions; segs: ``(S, 4)``.
    Returns:
        ``(P, A)`` ranges, the minimum over segments of the hit distance.
    """
    P, A = len(origins), len(dirs)
    out = np.full((P, A), max_range, dtype=np.float64)
    if len(segs) == 0:
        return out
    a = segs[:, :2]
    e = segs[:, 2:] - a
    # ray o + t u meets segment a + s e where t = cross(a-o, e)/cross(u, e), s = cross(a-o, u)/cross(u, e)
    den = dirs[:, 0:1] * e[None, :, 1] - dirs[:, 1:2] * e[None, :, 0]  # (A, S)
    ao = a[None, :, :] - origins[:, None, :]  # (P, S, 2)
    t_num = ao[..., 0] * e[None, :, 1] - ao[..., 1] * e[None, :, 0]  # (P, S)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(np.abs(den) > 1e-12, 1.0 / den, np.nan)  # (A, S)
        s_num = ao[:, None, :, 0] * dirs[None, :, None, 1] - ao[:, None, :, 1] * dirs[None, :, None, 0]  # (P, A, S)
        s = s_num * inv[None]
        t = t_num[:, None, :] * inv[None]
        hit = (s >= 0.0) & (s <= 1.0) & (t >= 0.0)
        t = np.where(hit, t, max_range)
    np.minimum(out, t.min(axis=-1), out=out)
    return out


def square_corners(pos: np.ndarray, theta: np.ndarray, half: float) -> np.ndarray:
    """Corners ``(..., 4, 2)`` of squares of half-side ``half`` at poses ``pos (..., 2)``, ``theta (...)``."""
    c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
    local = np.array([[half, half], [-half, half], [-half, -half], [half, -half]])
    x = pos[..., None, 0] + c * local[:, 0] - s * local[:, 1]
    y = pos[..., None, 1] + s * local[:, 0] + c * local[:, 1]
    return np.stack([x, y], axis=-1)


def squares_overlap_cs(dx, dy, c1, s1, c2, s2, half: float) -> np.ndarray:
    """:func:`squares_overlap` from the headings' cosines and sines (saves the trigonometry)."""
    cd = np.abs(c1 * c2 + s1 * s2)
    sd = np.abs(s2 * c1 - c2 * s1)
    reach = half * (1.0 + cd + sd)
    on1 = np.maximum(np.abs(dx * c1 + dy * s1), np.abs(-dx * s1 + dy * c1))
    on2 = np.maximum(np.abs(dx * c2 + dy * s2), np.abs(-dx * s2 + dy * c2))
    return (on1 <= reach) & (on2 <= reach)


def squares_overlap(d: np.ndarray, dtheta: np.ndarray, th1: np.ndarray, half: float) -> np.ndarray:
    """Separating-axis test for two equal squares.

    Args:
        d: ``(..., 2)`` centre of square 2 minus centre of square 1 (world frame).
        dtheta: heading of square 2 minus heading of square 1; th1: heading of square 1.
    Returns:
        bool ``(...)``: the squares overlap or touch.
    """
    reach = half * (1.0 + np.abs(np.cos(dtheta)) + np.abs(np.sin(dtheta)))
    c1, s1 = np.cos(th1), np.sin(th1)
    c2, s2 = np.cos(th1 + dtheta), np.sin(th1 + dtheta)
    dx, dy = d[..., 0], d[..., 1]
    on1 = np.maximum(np.abs(dx * c1 + dy * s1), np.abs(-dx * s1 + dy * c1))
    on2 = np.maximum(np.abs(dx * c2 + dy * s2), np.abs(-dx * s2 + dy * c2))
    return (on1 <= reach) & (on2 <= reach)
