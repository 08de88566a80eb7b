"""The batched navigation task of SPEC §2-4 over (E environments, N agents).

State is a set of arrays with the batch axes first; ``step`` has no Python loop over agents,
rays or segments. Each agent runs its own navigation parameter ``w`` (SPEC §1).

Observation (26 numbers, in this order; SPEC §3)::

    [0:18]  o_scan      18 bins of 20 deg from -180 deg (behind, turning left) to +180 deg,
                        min range per bin, 3 m cap, + N(0, 0.05), clipped to [0, 3]
    [18:20] o_velocity  (v, omega) * N(1, 0.05)
    [20:24] o_odometry  (dx/dt, dy/dt, cos(dtheta/dt), sin(dtheta/dt)) in the previous robot
                        frame, each * N(1, 0.05)
    [24:26] o_path      (cos phi, sin phi), phi = bearing of the next waypoint + N(0, 0.1)

Choices where the paper is silent (SPEC "unspecified"), kept consistent everywhere:

- Linear velocity rises toward the command at w_accV and falls at 2 m/s^2 (also into reverse).
- Time to collision (TTC) sweeps the 0.5 m square along the commanded (v, omega) arc in
  0.1 s samples: against the 18 noise-free scan points for obstacles (1 s horizon), and against
  the other agents' squares (extrapolated with their current velocities) within 3 m for the
  social term (4 s horizon; beyond it t_social reads 4 s, the largest w_socialLimit).
- Emergency stop: obstacle TTC < 1 s or agent TTC < 1 s: linear velocity 0 this step, r_stop.
  It also fires when the commanded turn alone would swing a corner of the square into a
  segment or another robot (checked exactly); then the turn is held too (v = omega = 0).
  Without this, a robot stopped close to a wall "collides" by turning in place, which the
  paper's rule (linear velocity only) does not prevent.
- Collision: if the new pose of a robot overlaps a segment or another robot, it stays at its
  previous pose with v = 0; that is a collision (r_stop too, counted apart from stops).
- The agent's pose starts each step collision-free, so no robot ever ends a step inside
  anything.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from sim import params as P
from sim.bank import World
from sim.geometry import squares_overlap, squares_overlap_cs
from sim.world import CELL, MAX_RANGE, N_ANGLES, N_BINS, ROBOT_HALF

DT = 0.15  #: seconds per step (SPEC §2)
V_MIN = -0.2  #: reverse speed limit (m/s)
DECEL = 2.0  #: slowing down (m/s^2)
STOP_TTC = 1.0  #: emergency stop threshold (s)
SOCIAL_RANGE = 3.0  #: other agents considered for t_social (m)
T_SOCIAL_MAX = 4.0  #: t_social horizon and cap (s)
TTC_STEP = 0.1  #: sweep sample spacing (s)
WAYPOINT_RADIUS = 1.0  #: waypoint reached below this distance (m)
R_BASE = -0.01
OBS_DIM = 26
SCAN_NOISE, SCALE_NOISE, PHI_NOISE = 0.05, 0.05, 0.1
MAX_GOALS = 512  #: goal sequence length per agent and episode
AGENT_RAYS = 12  #: rays per nearby agent for the dynamic part of the scan
SPAWN_SEPARATION = 1.0
SPAWN_JITTER = 0.03  #: uniform jitter (m) of a spawn around its cell centre, per axis
#: min clearance of a spawn cell: the square's half-diagonal (any heading) plus the jitter
SPAWN_CLEARANCE = ROBOT_HALF * math.sqrt(2) + SPAWN_JITTER * math.sqrt(2) + 0.01
SCAN_EXACT_SPREAD = 0.3  #: table cells disagreeing by more (m) -> the exact bin instead (see _scan)
BIN_CENTERS = np.deg2rad(-180.0 + 20.0 * (np.arange(N_BINS) + 0.5))
_BIN_COS, _BIN_SIN = np.cos(BIN_CENTERS), np.sin(BIN_CENTERS)
_BIN_START = (20 * np.arange(N_BINS) + 180) % 360  #: first ray of each bin relative to the heading (deg)

#: t_social sweep times: 0.1 s steps up to the stop threshold, 0.2 s beyond (s)
SOCIAL_TAUS = np.concatenate([np.arange(1, 11) * 0.1, 1.0 + np.arange(1, 16) * 0.2])

REWARD_PARTS = ("base", "waypointDist", "waypoint", "stop", "social")


@dataclass
class StepOutput:
    """What one ``step`` returns; arrays are ``(E, N)`` unless noted.

    ``obs`` is the observation after auto-reset (first of the next episode where ``truncated``);
    ``final_obs`` the last observation of the finished episode (same as obs elsewhere).
    ``parts`` holds the reward components (SPEC §4), ``reward`` their sum
    ``base + 0.1 waypointDist + waypoint + stop + social``.
    """

    obs: np.ndarray  # (E, N, 26) float32
    reward: np.ndarray
    parts: dict[str, np.ndarray]
    t_social: np.ndarray
    stop: np.ndarray  # emergency stop fired (bool)
    collision: np.ndarray  # bool
    truncated: np.ndarray  # (E,) bool
    final_obs: np.ndarray
    info: dict = field(default_factory=dict)


def command_to_velocity(action: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Action in [-1, 1]^2 -> desired (v in [-0.2, w_maxV], omega in [-w_maxW, w_maxW])."""
    a = np.clip(action, -1.0, 1.0)
    v = V_MIN + (a[..., 0] + 1.0) * 0.5 * (w[..., P.MAX_V] - V_MIN)
    om = a[..., 1] * w[..., P.MAX_W]
    return v, om


def arc_poses(v: np.ndarray, om: np.ndarray, taus: np.ndarray):
    """Poses relative to the start after moving on (v, omega) for times ``taus``: ``(..., T)``."""
    v, om = v[..., None], om[..., None]
    th = om * taus
    small = np.abs(om) < 1e-6
    safe = np.where(small, 1.0, om)
    r = v / safe
    x = np.where(small, v * taus, r * np.sin(th))
    y = np.where(small, 0.5 * v * om * taus**2, r * (1.0 - np.cos(th)))
    return x, y, th


class NavEnv:
    """Batched environment: ``E`` environments of ``N`` agents on the layouts of a :class:`World`.

    Args:
        world: compiled layouts; environment e uses ``world`` layout ``layout_ids[e]``.
        n_envs, n_agents, max_steps: batch sizes and the truncation step T.
        seed: everything random (spawns, goal sequences, noise) flows from it. Spawns and goals
            never depend on w, so two runs with one seed share starts and waypoints.
        layout_sampler: ``rng -> layout index`` called at each episode start; default: env e
            keeps layout ``e % len(world)``.
        params_sampler: ``(rng, n_agents) -> (N, 7)`` w for a new episode; default: keep the w
            given to :meth:`reset` (or mid_mid).
        shared_episodes: every environment gets the same starts, goals and noise (all envs on
            one layout): B parameters compared side by side in one batch, as a preference
            query's pair is.
    """

    def __init__(self, world: World, n_envs: int = 1, n_agents: int = 10, max_steps: int = 500,
                 seed: int = 0, layout_sampler: Callable | None = None,
                 params_sampler: Callable | None = None, shared_episodes: bool = False):
        self.world, self.E, self.N, self.T = world, int(n_envs), int(n_agents), int(max_steps)
        ss = np.random.SeedSequence(seed)
        noise_ss, reset_ss, param_ss, layout_ss = ss.spawn(4)
        self.noise_rng = np.random.default_rng(noise_ss)
        self._reset_seeds = reset_ss
        self.param_rng = np.random.default_rng(param_ss)
        self.layout_rng = np.random.default_rng(layout_ss)
        self.layout_sampler = layout_sampler
        self.params_sampler = params_sampler
        self.shared = bool(shared_episodes)
        self.episode = np.zeros(self.E, dtype=np.int64)
        E, N = self.E, self.N
        self.layout_id = np.arange(E) % len(world)
        self.pos = np.zeros((E, N, 2))
        self.theta = np.zeros((E, N))
        self.v = np.zeros((E, N))
        self.om = np.zeros((E, N))
        self.w = np.broadcast_to(P.BASELINES["mid_mid"], (E, N, P.DIM)).copy()
        self.goal_seq = np.zeros((E, N, MAX_GOALS), dtype=np.int64)
        self.goal_k = np.zeros((E, N), dtype=np.int64)
        self.wp_node = np.zeros((E, N), dtype=np.int64)
        self.prev_d = np.zeros((E, N))
        self.t = np.zeros(E, dtype=np.int64)
        self.clean_scan = np.full((E, N, N_BINS), MAX_RANGE)
        self._e_idx = np.arange(E)[:, None]

    # ------------------------------------------------------------------ reset

    def reset(self, w: np.ndarray | None = None) -> np.ndarray:
        """Start every environment; ``w``: ``(7,)``, ``(N, 7)`` or ``(E, N, 7)``. Returns obs."""
        if w is not None:
            self.w = np.broadcast_to(P.validate(w), (self.E, self.N, P.DIM)).copy()
        self._reset_envs(np.arange(self.E), keep_w=w is not None or self.params_sampler is None)
        return self._observe(np.zeros((self.E, self.N, 2)), np.zeros((self.E, self.N)))

    def _reset_envs(self, envs: np.ndarray, keep_w: bool = False) -> None:
        world = self.world
        for e in envs:  # episode starts only, never inside the step's hot path
            stream = 0 if self.shared else int(e)
            rng = np.random.default_rng([self._reset_seeds.entropy, stream, int(self.episode[e])])
            self.episode[e] += 1
            if self.layout_sampler is not None:
                self.layout_id[e] = int(self.layout_sampler(self.layout_rng))
            comp = world.layouts[self.layout_id[e]]
            if not keep_w and self.params_sampler is not None:
                self.w[e] = self.params_sampler(self.param_rng, self.N)
            starts = self._spawn(comp, rng)
            self.pos[e] = comp.cell_center(starts) + rng.uniform(-SPAWN_JITTER, SPAWN_JITTER, (self.N, 2))
            self.theta[e] = rng.uniform(-math.pi, math.pi, self.N)
            self.v[e] = 0.0
            self.om[e] = 0.0
            self.goal_seq[e] = self._goal_sequence(comp, rng)
            self.goal_k[e] = 0
            nodes = comp.ahead.shape[1]
            first_goal = comp.goal_nodes[self.goal_seq[e, :, 0]]
            # A start on the goal itself would make its first waypoint trivial: skip that goal.
            same = first_goal == starts
            self.goal_k[e, same] = 1
            g = self.goal_seq[e, np.arange(self.N), self.goal_k[e]]
            self.wp_node[e] = comp.ahead[g, starts]
            assert np.all(self.wp_node[e] >= 0) and nodes > 0
            self.t[e] = 0
        self._refresh_distance(envs)
        self.clean_scan[envs] = self._scan(envs)

    def _spawn(self, comp, rng) -> np.ndarray:
        """N free cells at least SPAWN_SEPARATION apart (rejection sampling), each with room for
        the square at any heading (free cells alone only guarantee FREE_CLEARANCE < half-diagonal)."""
        chosen: list[int] = []
        pts: list[np.ndarray] = []
        roomy = comp.free_nodes[comp.clearance.ravel()[comp.free_nodes] >= SPAWN_CLEARANCE]
        candidates = rng.permutation(roomy)
        centers = comp.cell_center(candidates)
        for node, c in zip(candidates, centers):
            if all(np.hypot(*(c - p)) >= SPAWN_SEPARATION for p in pts):
                chosen.append(int(node))
                pts.append(c)
                if len(chosen) == self.N:
                    return np.array(chosen)
        raise ValueError(f"layout {comp.layout.name} has no room for {self.N} agents")

    def _goal_sequence(self, comp, rng) -> np.ndarray:
        """Goal indices per agent, cycling through the layout's goal groups, no repeats in a row."""
        return _goal_sequences(comp.goal_groups, rng, self.N)

    # ------------------------------------------------------------------ step

    def step(self, action: np.ndarray) -> StepOutput:
        """Advance all agents by DT. ``action``: ``(E, N, 2)`` in [-1, 1]."""
        E, N, w = self.E, self.N, self.w
        action = np.asarray(action, dtype=np.float64).reshape(E, N, 2)
        v_cmd, om_cmd = command_to_velocity(action, w)

        ttc_obstacle = self._ttc_obstacles(v_cmd, om_cmd)
        t_social = self._ttc_agents(v_cmd, om_cmd)
        stop = (ttc_obstacle < STOP_TTC) | (t_social < STOP_TTC)

        # Velocity limits: angular at +-w_accW; linear up at w_accV, down at DECEL.
        dv_up, dv_dn = w[..., P.ACC_V] * DT, DECEL * DT
        v_new = np.where(v_cmd > self.v, np.minimum(v_cmd, self.v + dv_up), np.maximum(v_cmd, self.v - dv_dn))
        dom = w[..., P.ACC_W] * DT
        om_new = np.clip(om_cmd, self.om - dom, self.om + dom)
        # A turn that would swing a corner into something fires the emergency stop as well and
        # is held: the robot halts (v = omega = 0) instead of touching. Backing out straight is
        # always possible, so this never traps a robot.
        blocked = self._turn_blocked(_wrap(self.theta + om_new * DT))
        om_new = np.where(blocked, 0.0, om_new)
        stop |= blocked
        v_new = np.where(stop, 0.0, v_new)

        old_pos, old_th = self.pos.copy(), self.theta.copy()
        mid = old_th + 0.5 * om_new * DT
        new_pos = old_pos + (v_new * DT)[..., None] * np.stack([np.cos(mid), np.sin(mid)], axis=-1)
        new_th = _wrap(old_th + om_new * DT)
        collision = self._resolve_collisions(old_pos, old_th, new_pos, new_th, v_new)
        v_new = np.where(collision, 0.0, v_new)
        self.pos, self.theta = new_pos, new_th
        self.v, self.om = v_new, om_new

        # Waypoints and the distance reward.
        d = self._waypoint_distance()
        delta = d - self.prev_d
        r_wd = -np.sign(delta) * np.sqrt(np.abs(delta) / DT / w[..., P.MAX_V])
        reached = d < WAYPOINT_RADIUS
        self._advance_waypoints(reached)
        self._refresh_distance()

        self.clean_scan = self._scan()
        parts = {
            "base": np.full((E, N), R_BASE),
            "waypointDist": r_wd,
            "waypoint": reached.astype(np.float64),
            "stop": np.where(stop | collision, w[..., P.STOP], 0.0),
            "social": np.where(t_social < w[..., P.SOCIAL_LIMIT], w[..., P.SOCIAL], 0.0),
        }
        reward = parts["base"] + 0.1 * parts["waypointDist"] + parts["waypoint"] + parts["stop"] + parts["social"]
        dpos = new_pos - old_pos
        obs = self._observe(dpos, _wrap(new_th - old_th), old_th)

        self.t += 1
        truncated = self.t >= self.T
        final_obs = obs
        if truncated.any():
            final_obs = obs.copy()
            envs = np.flatnonzero(truncated)
            self._reset_envs(envs)
            fresh = self._observe(np.zeros((E, N, 2)), np.zeros((E, N)), draw_noise=False)
            obs = obs.copy()
            obs[envs] = fresh[envs]
        return StepOutput(obs, reward, parts, t_social, stop, collision, truncated, final_obs)

    # ------------------------------------------------------------------ pieces

    def _ttc_obstacles(self, v: np.ndarray, om: np.ndarray) -> np.ndarray:
        """First time (s) the commanded sweep puts a scan point inside the square; inf if none.

        Only scan points within reach are swept: in STOP_TTC the centre moves at most |v| STOP_TTC
        and the square reaches its half-diagonal further.
        """
        out = np.full((self.E, self.N), np.inf)
        taus = np.arange(1, int(round(STOP_TTC / TTC_STEP)) + 1) * TTC_STEP  # (K,)
        r = self.clean_scan  # (E, N, B)
        reach = np.minimum(np.abs(v) * STOP_TTC + ROBOT_HALF * math.sqrt(2), MAX_RANGE)
        e, n, b = np.nonzero(r < reach[..., None])
        if len(e) == 0:
            return out
        x, y, th = arc_poses(v[e, n], om[e, n], taus)  # (C, K)
        rb = r[e, n, b][:, None]
        dx, dy = rb * _BIN_COS[b][:, None] - x, rb * _BIN_SIN[b][:, None] - y
        c, s = np.cos(th), np.sin(th)
        inside = (np.abs(dx * c + dy * s) <= ROBOT_HALF) & (np.abs(-dx * s + dy * c) <= ROBOT_HALF)
        first = np.where(inside.any(axis=-1), taus[np.argmax(inside, axis=-1)], np.inf)
        np.minimum.at(out, (e, n), first)
        return out

    def _pairs(self, radius: float):
        """Ordered pairs (e, i, j), i != j, with centres closer than ``radius``."""
        d = self.pos[:, None, :, :] - self.pos[:, :, None, :]  # d[e, i, j] = pos_j - pos_i
        dist2 = np.sum(d * d, axis=-1)
        near = dist2 < radius * radius
        near[:, np.arange(self.N), np.arange(self.N)] = False
        e, i, j = np.nonzero(near)
        return e, i, j, d[e, i, j]

    def _ttc_agents(self, v: np.ndarray, om: np.ndarray) -> np.ndarray:
        """t_social: first time the ego's commanded sweep meets another agent's extrapolated
        square (within SOCIAL_RANGE), capped at T_SOCIAL_MAX."""
        out = np.full((self.E, self.N), T_SOCIAL_MAX)
        e, i, j, d = self._pairs(SOCIAL_RANGE)
        if len(e) == 0:
            return out
        taus = SOCIAL_TAUS
        th_i, th_j = self.theta[e, i], self.theta[e, j]
        # Arcs once per agent (commanded for the ego, current for the other), then per pair.
        ego, other = arc_poses(v, om, taus), arc_poses(self.v, self.om, taus)  # (E, N, K) each
        xi, yi, ai = (a[e, i] for a in ego)  # ego frame, (P, K)
        xj, yj, aj = (a[e, j] for a in other)  # other's own frame
        ci, si = np.cos(th_i)[:, None], np.sin(th_i)[:, None]
        cj, sj = np.cos(th_j)[:, None], np.sin(th_j)[:, None]
        rx = d[:, 0:1] + (xj * cj - yj * sj) - (xi * ci - yi * si)
        ry = d[:, 1:2] + (xj * sj + yj * cj) - (xi * si + yi * ci)
        # Circumscribed discs first: the exact square test runs only where they touch.
        close = rx * rx + ry * ry <= (2 * ROBOT_HALF * math.sqrt(2)) ** 2
        p, k = np.nonzero(close)
        hit = np.zeros(close.shape, bool)
        if len(p):
            cai, sai = np.cos(ai[p, k]), np.sin(ai[p, k])
            caj, saj = np.cos(aj[p, k]), np.sin(aj[p, k])
            c1 = ci[p, 0] * cai - si[p, 0] * sai
            s1 = si[p, 0] * cai + ci[p, 0] * sai
            c2 = cj[p, 0] * caj - sj[p, 0] * saj
            s2 = sj[p, 0] * caj + cj[p, 0] * saj
            hit[p, k] = squares_overlap_cs(rx[p, k], ry[p, k], c1, s1, c2, s2, ROBOT_HALF)
        first = np.where(hit.any(axis=1), taus[np.argmax(hit, axis=1)], T_SOCIAL_MAX)
        np.minimum.at(out, (e, i), first)
        return out

    def _resolve_collisions(self, old_pos, old_th, new_pos, new_th, v_new) -> np.ndarray:
        """Revert robots whose new pose overlaps a segment or another robot (in place)."""
        # Only robots whose new square may reach a segment get the exact test. The bound is the
        # exact clearance of the nearest table cell (1-Lipschitz), not the scan: 1-degree rays
        # overestimate the distance to a wall seen end-on by several centimetres.
        reach = np.abs(v_new) * DT + ROBOT_HALF * math.sqrt(2) + 1e-3
        cand = self._static_clearance(old_pos) < reach
        collision = np.zeros((self.E, self.N), bool)
        if cand.any():
            e, i = np.nonzero(cand)
            hit = self._overlaps_static(e, new_pos[e, i], new_th[e, i])
            collision[e[hit], i[hit]] = True
        for _ in range(self.N + 1):  # each pass can only revert more robots; N+1 passes suffice
            new_pos[collision] = old_pos[collision]
            new_th[collision] = old_th[collision]
            d = new_pos[:, None, :, :] - new_pos[:, :, None, :]
            close = np.sum(d * d, axis=-1) < (2 * ROBOT_HALF * math.sqrt(2)) ** 2
            close[:, np.arange(self.N), np.arange(self.N)] = False
            e, i, j = np.nonzero(close)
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
        return collision

    def _static_clearance(self, pos: np.ndarray) -> np.ndarray:
        """Lower bound ``(E, N)`` on the distance from ``pos (E, N, 2)`` to the nearest segment."""
        w = self.world
        lid = self.layout_id[:, None]
        nx, ny = w.nx[lid], w.ny[lid]
        f = (pos - w.origin[lid]) / CELL
        ix = np.clip(np.floor(f[..., 0]).astype(np.int64), 0, nx - 1)
        iy = np.clip(np.floor(f[..., 1]).astype(np.int64), 0, ny - 1)
        off = np.hypot(f[..., 0] - ix - 0.5, f[..., 1] - iy - 0.5) * CELL
        return w.clearance[w.cell_offset[lid] + ix * ny + iy] - off

    def _turn_blocked(self, new_th: np.ndarray) -> np.ndarray:
        """Robots whose square, turned in place to ``new_th``, would touch a segment or another
        robot's current square: ``(E, N)`` bool (exact tests, near candidates only)."""
        blocked = np.zeros((self.E, self.N), bool)
        turning = np.abs(_wrap(new_th - self.theta)) > 1e-12
        near = turning & (self._static_clearance(self.pos) < ROBOT_HALF * math.sqrt(2) + 0.02)
        if near.any():
            e, i = np.nonzero(near)
            blocked[e, i] = self._overlaps_static(e, self.pos[e, i], new_th[e, i])
        d = self.pos[:, None, :, :] - self.pos[:, :, None, :]
        close = np.sum(d * d, axis=-1) < (2 * ROBOT_HALF * math.sqrt(2)) ** 2
        close[:, np.arange(self.N), np.arange(self.N)] = False
        close &= turning[:, :, None]
        e, i, j = np.nonzero(close)
        if len(e):
            hit = squares_overlap(d[e, i, j], self.theta[e, j] - new_th[e, i], new_th[e, i], ROBOT_HALF - 1e-9)
            blocked[e[hit], i[hit]] = True
        return blocked

    def _overlaps_static(self, e: np.ndarray, pos: np.ndarray, th: np.ndarray) -> np.ndarray:
        """Exact test: does the square at ``pos (C, 2)``, ``th (C,)`` touch any segment of its layout?"""
        segs = self.world.segments[self.layout_id[e]]  # (C, S, 4)
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        # Segment endpoints in the robot frame.
        ax, ay = segs[..., 0] - pos[:, 0:1], segs[..., 1] - pos[:, 1:2]
        bx, by = segs[..., 2] - pos[:, 0:1], segs[..., 3] - pos[:, 1:2]
        p0 = np.stack([ax * c + ay * s, -ax * s + ay * c], axis=-1)
        p1 = np.stack([bx * c + by * s, -bx * s + by * c], axis=-1)
        return np.any(_segment_hits_box(p0, p1, ROBOT_HALF), axis=1)

    def _waypoint_distance(self) -> np.ndarray:
        return np.linalg.norm(self._waypoint_xy() - self.pos, axis=-1)

    def _waypoint_xy(self) -> np.ndarray:
        w = self.world
        lid = self.layout_id[:, None]
        ny = w.ny[lid]
        ix, iy = np.divmod(self.wp_node, ny)
        return w.origin[lid] + (np.stack([ix, iy], axis=-1) + 0.5) * CELL

    def current_goal(self) -> np.ndarray:
        """Goal index (into the layout's goals) each agent is heading for: ``(E, N)``."""
        return np.take_along_axis(self.goal_seq, self.goal_k[..., None], axis=-1)[..., 0]

    def _advance_waypoints(self, reached: np.ndarray) -> None:
        if not reached.any():
            return
        w = self.world
        lid = np.broadcast_to(self.layout_id[:, None], reached.shape)
        goal_local = self.current_goal()
        goal_node = self._goal_node(lid, goal_local)
        at_goal = reached & (self.wp_node == goal_node)
        self.goal_k = np.where(at_goal, np.minimum(self.goal_k + 1, MAX_GOALS - 1), self.goal_k)
        g = self.current_goal()
        n_cells = w.nx[lid] * w.ny[lid]
        idx = w.ahead_offset[lid] + g * n_cells + self.wp_node
        nxt = w.ahead[idx]
        self.wp_node = np.where(reached & (nxt >= 0), nxt, self.wp_node)

    def _goal_node(self, lid: np.ndarray, goal_local: np.ndarray) -> np.ndarray:
        table = self._goal_node_table()
        return table[lid, goal_local]

    def _goal_node_table(self) -> np.ndarray:
        if not hasattr(self, "_goal_nodes"):
            g_max = max(len(c.goal_nodes) for c in self.world.layouts)
            tab = np.full((len(self.world), g_max), -1, dtype=np.int64)
            for k, c in enumerate(self.world.layouts):
                tab[k, : len(c.goal_nodes)] = c.goal_nodes
            self._goal_nodes = tab
        return self._goal_nodes

    def _refresh_distance(self, envs: np.ndarray | None = None) -> None:
        d = self._waypoint_distance()
        if envs is None:
            self.prev_d = d
        else:
            self.prev_d[envs] = d[envs]

    def _scan(self, envs: np.ndarray | None = None) -> np.ndarray:
        """Noise-free 18-bin scan: static table lookup (bilinear) min'ed with other agents."""
        envs = np.arange(self.E) if envs is None else np.asarray(envs)
        w = self.world
        lid = self.layout_id[envs][:, None, None]  # (e, 1, 1)
        pos, th = self.pos[envs], self.theta[envs]
        f = (pos - w.origin[lid[:, :, 0]]) / CELL - 0.5  # (e, N, 2)
        nx, ny = w.nx[lid[..., 0]], w.ny[lid[..., 0]]
        i0 = np.clip(np.floor(f[..., 0]).astype(np.int64), 0, nx - 2)
        j0 = np.clip(np.floor(f[..., 1]).astype(np.int64), 0, ny - 2)
        tx = np.clip(f[..., 0] - i0, 0.0, 1.0)[..., None]
        ty = np.clip(f[..., 1] - j0, 0.0, 1.0)[..., None]
        # First 1-degree ray of each bin: heading - 180 deg + 20 deg per bin, rounded, mod 360.
        k = (np.floor(np.rad2deg(th) + 0.5).astype(np.int64) % N_ANGLES)[..., None] + _BIN_START
        k -= N_ANGLES * (k >= N_ANGLES)
        # Flat indices into the (cells, 360) table: one take per corner is much cheaper than
        # two-dimensional fancy indexing.
        base = (w.cell_offset[lid[..., 0]] + i0 * ny + j0)[..., None] * N_ANGLES + k  # (e, N, B)
        step_x = ny[..., None] * N_ANGLES
        flat = w.scan.reshape(-1)
        s00 = flat.take(base).astype(np.float64)
        s10 = flat.take(base + step_x).astype(np.float64)
        s01 = flat.take(base + N_ANGLES).astype(np.float64)
        s11 = flat.take(base + step_x + N_ANGLES).astype(np.float64)
        lo_y = s00 + (s10 - s00) * tx
        scan = lo_y + (s01 + (s11 - s01) * tx - lo_y) * ty
        # Where the four cells disagree, an obstacle edge crosses the bin's border between them
        # and the blend is meaningless (a wall corner 0.3 m ahead can read 2 m): those few bins
        # get the exact minimum over the wedge instead.
        lo = np.minimum(np.minimum(s00, s10), np.minimum(s01, s11))
        hi = np.maximum(np.maximum(s00, s10), np.maximum(s01, s11))
        fe, fi, fb = np.nonzero(hi - lo > SCAN_EXACT_SPREAD)
        if len(fe):
            a0 = th[fe, fi] - math.pi + fb * (2 * math.pi / N_BINS)
            scan[fe, fi, fb] = _wedge_min_range(pos[fe, fi], a0, 2 * math.pi / N_BINS,
                                                self.layout_id[envs][fe], w.segments)
        return self._scan_agents(envs, scan)

    def _scan_agents(self, envs: np.ndarray, scan: np.ndarray) -> np.ndarray:
        """Min the scan with rays at the other agents' squares (only pairs within range)."""
        pos, th = self.pos[envs], self.theta[envs]
        d = pos[:, None, :, :] - pos[:, :, None, :]
        dist = np.linalg.norm(d, axis=-1)
        reach = MAX_RANGE + ROBOT_HALF * math.sqrt(2)
        near = dist < reach
        near[:, np.arange(self.N), np.arange(self.N)] = False
        e, i, j = np.nonzero(near)
        if len(e) == 0:
            return scan
        dd, r = d[e, i, j], dist[e, i, j]
        bearing = np.arctan2(dd[:, 1], dd[:, 0])
        half = np.arcsin(np.minimum(1.0, ROBOT_HALF * math.sqrt(2) / np.maximum(r, 1e-6)))
        offs = np.linspace(-1.0, 1.0, AGENT_RAYS)
        ang = bearing[:, None] + half[:, None] * offs  # (P, R) world angles
        # Ray from observer i in the frame of square j.
        cj, sj = np.cos(th[e, j])[:, None], np.sin(th[e, j])[:, None]
        ox, oy = -dd[:, 0:1], -dd[:, 1:2]  # observer relative to j
        lox, loy = ox * cj + oy * sj, -ox * sj + oy * cj
        ux, uy = np.cos(ang), np.sin(ang)
        lux, luy = ux * cj + uy * sj, -ux * sj + uy * cj
        t_hit = _ray_box(lox, loy, lux, luy, ROBOT_HALF)
        rel = _wrap(ang - th[e, i][:, None])
        b = np.clip(((rel + math.pi) / (2 * math.pi / N_BINS)).astype(np.int64), 0, N_BINS - 1)
        flat = scan.reshape(-1)
        idx = ((e[:, None] * self.N + i[:, None]) * N_BINS + b)
        np.minimum.at(flat, idx.ravel(), np.minimum(t_hit, MAX_RANGE).ravel())
        return flat.reshape(scan.shape)

    def _observe(self, dpos, dth, old_th=None, draw_noise: bool = True) -> np.ndarray:
        E, N = self.E, self.N
        old_th = self.theta if old_th is None else old_th
        if draw_noise:
            # Fixed shapes every step: the noise stream never depends on w or on events.
            B = 1 if self.shared else E
            self._noise = (
                self.noise_rng.normal(0.0, SCAN_NOISE, (B, N, N_BINS)),
                self.noise_rng.normal(1.0, SCALE_NOISE, (B, N, 6)),
                self.noise_rng.normal(0.0, PHI_NOISE, (B, N)),
            )
        n_scan, n_scale, n_phi = self._noise
        obs = np.empty((E, N, OBS_DIM), dtype=np.float32)
        obs[..., :18] = np.clip(self.clean_scan + n_scan, 0.0, MAX_RANGE)
        c, s = np.cos(old_th), np.sin(old_th)
        local_dx = (dpos[..., 0] * c + dpos[..., 1] * s) / DT
        local_dy = (-dpos[..., 0] * s + dpos[..., 1] * c) / DT
        rate = dth / DT
        raw = np.stack([self.v, self.om, local_dx, local_dy, np.cos(rate), np.sin(rate)], axis=-1)
        obs[..., 18:24] = raw * n_scale
        rel = self._waypoint_xy() - self.pos
        phi = np.arctan2(rel[..., 1], rel[..., 0]) - self.theta + n_phi
        obs[..., 24] = np.cos(phi)
        obs[..., 25] = np.sin(phi)
        return obs

    # ------------------------------------------------------------------ views

    def waypoints_xy(self) -> np.ndarray:
        """Current waypoint of every agent in world coordinates: ``(E, N, 2)``."""
        return self._waypoint_xy()


def _goal_sequences(groups, rng, n_agents: int) -> np.ndarray:
    """``(n_agents, MAX_GOALS)`` goal indices: cycle through ``groups``, never the same twice in a row."""
    if len(groups) == 1:
        g = np.asarray(groups[0])
        if len(g) < 2:
            return np.full((n_agents, MAX_GOALS), g[0])
        steps = rng.integers(1, len(g), size=(n_agents, MAX_GOALS))
        pos = (rng.integers(len(g), size=(n_agents, 1)) + np.cumsum(steps, axis=1)) % len(g)
        return g[pos]
    start = rng.integers(len(groups), size=(n_agents, 1))
    which = (start + np.arange(MAX_GOALS)) % len(groups)
    out = np.empty((n_agents, MAX_GOALS), dtype=np.int64)
    for k, g in enumerate(groups):  # a handful of groups, at reset only
        mask = which == k
        out[mask] = np.asarray(g)[rng.integers(len(g), size=mask.sum())]
    return out


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _ray_box(ox, oy, ux, uy, half):
    """Slab test: distance along rays (origin o, direction u, box frame) to the box; inf if missed."""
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


def _wedge_min_range(origin: np.ndarray, a0: np.ndarray, width: float, lid: np.ndarray,
                     segments: np.ndarray) -> np.ndarray:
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
    c0, s0, c1, s1 = np.cos(a0), np.sin(a0), np.cos(a0 + width), np.sin(a0 + width)
    ox, oy = origin[:, 0], origin[:, 1]
    bx0 = np.minimum(0.0, reach * np.minimum(c0, c1)) + ox
    bx1 = np.maximum(0.0, reach * np.maximum(c0, c1)) + ox
    by0 = np.minimum(0.0, reach * np.minimum(s0, s1)) + oy
    by1 = np.maximum(0.0, reach * np.maximum(s0, s1)) + oy
    one = len(segments) == 1
    segs = segments[:1] if one else segments[lid]  # (1 or F, S, 4): no copy for one layout
    x1, y1, x2, y2 = segs[..., 0], segs[..., 1], segs[..., 2], segs[..., 3]
    meet = ((np.minimum(x1, x2) <= bx1[:, None]) & (np.maximum(x1, x2) >= bx0[:, None])
            & (np.minimum(y1, y2) <= by1[:, None]) & (np.maximum(y1, y2) >= by0[:, None]))
    f, k = np.nonzero(meet)  # NaN padding compares False
    if len(f) == 0:
        return out
    seg = segs[0, k] if one else segs[f, k]
    ax, ay = seg[:, 0] - ox[f], seg[:, 1] - oy[f]
    ex, ey = seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]
    u0x, u0y, u1x, u1y = c0[f], s0[f], c1[f], s1[f]
    lo, hi = np.zeros(len(f)), np.ones(len(f))
    with np.errstate(divide="ignore", invalid="ignore"):
        # Inside the wedge: left of u0 (cross(u0, q) >= 0) and right of u1 (cross(q, u1) >= 0);
        # each is c + t d >= 0 along the segment q = a + t e.
        for c, d in ((u0x * ay - u0y * ax, u0x * ey - u0y * ex), (ax * u1y - ay * u1x, ex * u1y - ey * u1x)):
            r = -c / d
            lo = np.where(d > 0, np.maximum(lo, r), lo)
            hi = np.where(d < 0, np.minimum(hi, r), hi)
            hi = np.where((d == 0) & (c < 0), -1.0, hi)
    t = np.clip(-(ax * ex + ay * ey) / np.maximum(ex * ex + ey * ey, 1e-12), lo, hi)
    dist = np.where(lo <= hi, np.hypot(ax + t * ex, ay + t * ey), MAX_RANGE)
    np.minimum.at(out, f, dist)
    return out


def _segment_hits_box(p0: np.ndarray, p1: np.ndarray, half: float) -> np.ndarray:
    """Do segments ``p0 -> p1`` (box frame, ``(..., 2)``) touch the axis-aligned box |x|,|y| <= half?

    Liang-Barsky clipping; NaN segments (padding) never hit.
    """
    dx, dy = p1[..., 0] - p0[..., 0], p1[..., 1] - p0[..., 1]
    t0 = np.zeros(dx.shape)
    t1 = np.ones(dx.shape)
    ok = np.isfinite(dx) & np.isfinite(dy)
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q in ((-dx, p0[..., 0] + half), (dx, half - p0[..., 0]),
                     (-dy, p0[..., 1] + half), (dy, half - p0[..., 1])):
            par = np.abs(p) < 1e-12
            ok &= ~(par & (q < 0))
            r = q / np.where(par, 1.0, p)
            t0 = np.where(~par & (p < 0), np.maximum(t0, r), t0)
            t1 = np.where(~par & (p > 0), np.minimum(t1, r), t1)
    return ok & (t0 <= t1)
