"""Helpers for the simulator tests: a custom empty square room, placing robots, hand geometry.

Tests that need a particular scene build a small custom :class:`~sim.layout.Layout` and place
robots by setting the environment's state arrays directly (a reset's spawn is random).
"""
from __future__ import annotations

import math

import numpy as np

from sim import params as P
from sim.bank import World
from sim.env import NavEnv
from sim.layout import Layout, Obstacle, box_walls, rect

ROOM = 8.0  #: side (m) of the empty square test room


def square_room(side: float = ROOM, obstacles=(), name: str = "box") -> Layout:
    """An empty ``side`` x ``side`` room: four walls and the given obstacles."""
    walls = np.asarray(box_walls(0, 0, side, side), dtype=np.float64)
    return Layout(name, 0, (0.0, 0.0, side, side), walls, tuple(obstacles))


def pole(cx: float, cy: float, side: float = 0.06) -> Obstacle:
    return Obstacle("pillar", rect(cx, cy, side, side), 1.0)


def place(env: NavEnv, pos, theta, v=None, om=None) -> None:
    """Put env 0's agents at ``pos (N, 2)``, ``theta (N,)`` (and speeds), refresh the scan and
    the waypoint distance as a reset would."""
    env.pos[0] = np.asarray(pos, dtype=np.float64).reshape(env.N, 2)
    env.theta[0] = np.asarray(theta, dtype=np.float64).reshape(env.N)
    env.v[0] = 0.0 if v is None else v
    env.om[0] = 0.0 if om is None else om
    env.clean_scan = env._scan()
    env._refresh_distance()


def make_env(world: World, n_agents: int = 1, w=None, seed: int = 0, max_steps: int = 1000) -> NavEnv:
    env = NavEnv(world, n_envs=1, n_agents=n_agents, max_steps=max_steps, seed=seed)
    env.reset(P.BASELINES["mid_mid"] if w is None else w)
    return env


def action_for(v: float, om: float, w) -> np.ndarray:
    """The action in [-1, 1]^2 that commands (v, omega) under ``w`` (inverse of command_to_velocity)."""
    w = np.asarray(w, dtype=np.float64)
    a_v = 2.0 * (v + 0.2) / (w[P.MAX_V] + 0.2) - 1.0
    return np.array([a_v, om / w[P.MAX_W]])


def room_ray_range(p, angle: float, side: float = ROOM, cap: float = 3.0) -> float:
    """Distance from ``p`` inside the empty room along ``angle`` to the first wall (capped)."""
    c, s = math.cos(angle), math.sin(angle)
    ts = []
    if c > 1e-12:
        ts.append((side - p[0]) / c)
    elif c < -1e-12:
        ts.append(-p[0] / c)
    if s > 1e-12:
        ts.append((side - p[1]) / s)
    elif s < -1e-12:
        ts.append(-p[1] / s)
    return min(min(ts), cap)
