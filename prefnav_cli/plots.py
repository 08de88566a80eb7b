"""Top-down pictures of layouts and trajectories (matplotlib, headless)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from sim.layout import Layout  # noqa: E402
from sim.params import describe  # noqa: E402
from sim.trajectory import Trajectory, summary  # noqa: E402

COLORS = {"table": "#b58b5a", "chair": "#d9b88f", "counter": "#7a5230", "box": "#8c8c8c",
          "cylinder": "#6f8fa8", "pillar": "#555555", "door": "#3a7d44"}


def draw_layout(ax, layout: Layout) -> None:
    segs = np.asarray(layout.walls).reshape(-1, 2, 2)
    ax.add_collection(LineCollection(segs, colors="#222222", linewidths=2.5))
    for ob in layout.obstacles:
        ax.add_patch(Polygon(ob.polygon, closed=True, fc=COLORS.get(ob.kind, "#999999"), ec="#333333", lw=0.6))
    x0, y0, x1, y1 = layout.bounds
    ax.set_xlim(x0 - 0.3, x1 + 0.3)
    ax.set_ylim(y0 - 0.3, y1 + 0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def show_layout(compiled, path_xy: np.ndarray | None, out: str | Path) -> None:
    """Layout, spawn area (free cells), goals and an example path."""
    layout = compiled.layout
    fig, ax = plt.subplots(figsize=(8, 8 * (layout.bounds[3] - layout.bounds[1]) / (layout.bounds[2] - layout.bounds[0]) + 0.8))
    free = compiled.cell_center(compiled.free_nodes)
    ax.scatter(free[:, 0], free[:, 1], s=1.5, c="#cfe8cf", marker="s", lw=0, label="spawn / path area")
    draw_layout(ax, layout)
    goals = compiled.cell_center(compiled.goal_nodes)
    ax.scatter(goals[:, 0], goals[:, 1], marker="*", s=90, c="#d62728", zorder=5, label="goals")
    if path_xy is not None and len(path_xy):
        ax.plot(path_xy[:, 0], path_xy[:, 1], "-o", c="#1f77b4", ms=4, lw=1.5, zorder=6, label="example path (waypoints)")
    ax.set_title(f"layout {layout.name} (seed {layout.seed})")
    ax.legend(loc="upper left", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_trajectory(traj: Trajectory, layout: Layout, out: str | Path) -> None:
    """Paths coloured by time; emergency stops (orange) and collisions (red x) marked."""
    fig, ax = plt.subplots(figsize=(9, 7.5))
    draw_layout(ax, layout)
    T = traj.steps
    norm = plt.Normalize(0, T * traj.dt)
    for i in range(traj.n_agents):
        xy = traj.poses[:, i, :2]
        segs = np.stack([xy[:-1], xy[1:]], axis=1)
        lc = LineCollection(segs, cmap="viridis", norm=norm, linewidths=1.6)
        lc.set_array(np.arange(T) * traj.dt)
        ax.add_collection(lc)
        ax.plot(*xy[0], "o", c="k", ms=4)
    st = traj.stop & ~traj.collision
    if st.any():
        t, i = np.nonzero(st)
        p = traj.poses[t + 1, i, :2]
        ax.scatter(p[:, 0], p[:, 1], s=10, c="orange", zorder=4, label=f"emergency stops ({st.sum()})")
    if traj.collision.any():
        t, i = np.nonzero(traj.collision)
        p = traj.poses[t + 1, i, :2]
        ax.scatter(p[:, 0], p[:, 1], s=25, c="red", marker="x", zorder=5, label=f"collisions ({traj.collision.sum()})")
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="viridis"), ax=ax, label="time (s)", shrink=0.8)
    s = summary(traj)
    ax.set_title(f"{traj.layout}: {traj.n_agents} agents, {T} steps, {traj.controller}\n"
                 f"{describe(traj.w[0])}\nspeed {s['mean_speed']:.2f} m/s, "
                 f"{s['waypoints_per_agent']:.1f} waypoints/agent, score {s['score']:.1f}", fontsize=8)
    if st.any() or traj.collision.any():
        ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
