"""Several compiled layouts as flat arrays, so environments on different layouts step together."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.layout import Layout, make_layout
from sim.world import N_ANGLES, CompiledLayout, compile_layout


@dataclass
class World:
    """Compiled layouts ``0 .. L-1`` concatenated.

    ``scan[cell_offset[l] + ix * ny[l] + iy]`` is cell (ix, iy) of layout l;
    ``ahead[ahead_offset[l] + g * n_cells[l] + node]`` its next-waypoint table; ``segments[l]``
    is padded with NaN segments (which nothing hits); ``clearance`` is indexed like ``scan``.
    """

    layouts: list[CompiledLayout]
    scan: np.ndarray  # (cells, 360) float16
    cell_offset: np.ndarray  # (L,)
    nx: np.ndarray
    ny: np.ndarray
    origin: np.ndarray  # (L, 2)
    ahead: np.ndarray  # flat int32 (local node indices)
    ahead_offset: np.ndarray
    segments: np.ndarray  # (L, S_max, 4)
    clearance: np.ndarray  # (cells,) float64 distance from each cell centre to the nearest segment

    @classmethod
    def from_compiled(cls, compiled: list[CompiledLayout]) -> "World":
        cells = [c.shape[0] * c.shape[1] for c in compiled]
        cell_offset = np.concatenate([[0], np.cumsum(cells)[:-1]]).astype(np.int64)
        ahead_sizes = [c.ahead.size for c in compiled]
        ahead_offset = np.concatenate([[0], np.cumsum(ahead_sizes)[:-1]]).astype(np.int64)
        s_max = max(len(c.segments) for c in compiled)
        segs = np.full((len(compiled), s_max, 4), np.nan)
        for i, c in enumerate(compiled):
            segs[i, : len(c.segments)] = c.segments
        return cls(
            layouts=list(compiled),
            scan=np.concatenate([c.scan.reshape(-1, N_ANGLES) for c in compiled]),
            cell_offset=cell_offset,
            nx=np.array([c.shape[0] for c in compiled]),
            ny=np.array([c.shape[1] for c in compiled]),
            origin=np.stack([c.origin for c in compiled]),
            ahead=np.concatenate([c.ahead.ravel() for c in compiled]),
            ahead_offset=ahead_offset,
            segments=segs,
            clearance=np.concatenate([c.clearance.ravel() for c in compiled]).astype(np.float64),
        )

    @classmethod
    def build(cls, layouts: list[Layout] | Layout) -> "World":
        if isinstance(layouts, Layout):
            layouts = [layouts]
        return cls.from_compiled([compile_layout(layout) for layout in layouts])

    @classmethod
    def named(cls, name: str, seed: int = 0) -> "World":
        return cls.build(make_layout(name, seed))

    def __len__(self) -> int:
        return len(self.layouts)
