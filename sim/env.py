"""The batched navigation task of SPEC §2-4 over (E environments, N agents).

This module holds the episode (reset, spawns, goals), the step (dynamics and the reward) and the
observation; the lidar is :mod:`sim.scan`, the time-to-collision, stop and collision tests are
:mod:`sim.contacts`, and the constants and motion model they share are :mod:`sim.env_core`.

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
  0.1 s samples: against the walls and obstacles themselves, by the exact square-segment test
  (1 s horizon), and against the other agents' squares (extrapolated with their current
  velocities) within 3 m for the social term (4 s horizon; beyond it t_social reads 4 s, the
  largest w_socialLimit). SPEC §2 names the scan points for obstacles; the 18 bins' points,
  each at its bin's centre direction, let table corners into the square unseen and put a wall
  beside the robot inside it (see :meth:`NavEnv._sweep_touches_static`). A real lidar has far
  more rays than the 18 bins the policy observes; the observation is unchanged.
- Emergency stop: the obstacle sweep touches something within 1 s, or agent TTC < 1 s, or the
  sweep puts a scan point of another agent (taken as standing still) inside the square within
  1 s: linear velocity 0 this step, r_stop.
  It also fires when the commanded turn alone would swing a corner of the square into a
  segment or another robot (checked exactly); then the turn is held too (v = omega = 0).
  Without this, a robot stopped close to a wall "collides" by turning in place, which the
  paper's rule (linear velocity only) does not prevent. Of two neighbours whose turns are
  each free alone but meet together, the higher index is held and the other turns.
- Collision: if the new pose of a robot overlaps a segment or another robot, it stays at its
  previous pose with v = 0; that is a collision (r_stop too, counted apart from stops).
- The agent's pose starts each step collision-free, so no robot ever ends a step inside
  anything.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from sim import params as P
from sim.bank import World
from sim.contacts import ContactsMixin
from sim.scan import ScanMixin
from sim.world import CELL, MAX_RANGE, N_ANGLES, N_BINS, ROBOT_HALF

# The environment's constants and helpers live in sim.env_core, the scan in sim.scan, the contact
# tests in sim.contacts; their public names stay importable from here, where callers knew them.
from sim.env_core import *  # noqa: F401,F403
from sim.env_core import (_arc, _clip, _nonzero, _norm, _pair_offsets, _pose_after, _may_touch,  # noqa: F401
                          _stack_last, _wrap, _wrap_large, _OBSTACLE_TAUS, _RAY_OFFSETS, _BIN_COS, _BIN_SIN,
                          _BIN_START, _CORNER_X, _CORNER_Y, _SIGNS)
from sim.scan import SEGMENT_GROUP, SegmentBoxes, _ray_box, _wedge_min_range  # noqa: F401
from sim.contacts import NEAR_SEGMENT_RADIUS, _near_segments, _segment_hits_box, _segment_hits_box_xy  # noqa: F401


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


class NavEnv(ScanMixin, ContactsMixin):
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
            query's pair is. ``seed`` may then be a sequence of G seeds: the envs form G
            consecutive groups of ``n_envs / G``, and each group runs exactly as a shared
            ``NavEnv(seed=seed[g])`` of its own would (G query pairs in one batch).
    """

    def __init__(self, world: World, n_envs: int = 1, n_agents: int = 10, max_steps: int = 500,
                 seed: int | Sequence[int] = 0, layout_sampler: Callable | None = None,
                 params_sampler: Callable | None = None, shared_episodes: bool = False):
        self.world, self.E, self.N, self.T = world, int(n_envs), int(n_agents), int(max_steps)
        seeds = seed_list(seed)
        if len(seeds) > 1:
            if not shared_episodes:
                raise ValueError("several seeds need shared_episodes=True (one seed per group of envs)")
            if self.E % len(seeds):
                raise ValueError(f"n_envs={self.E} does not split into {len(seeds)} equal groups")
            if layout_sampler is not None or params_sampler is not None:
                raise ValueError("groups of envs with their own seeds keep their layout and w")
        streams = [np.random.SeedSequence(x).spawn(4) for x in seeds]
        self.noise_rngs = [np.random.default_rng(st[0]) for st in streams]
        self._group_entropy = [st[1].entropy for st in streams]  #: of each group's reset stream
        self.param_rng = np.random.default_rng(streams[0][2])
        self.layout_rng = np.random.default_rng(streams[0][3])
        self.layout_sampler = layout_sampler
        self.params_sampler = params_sampler
        self.shared = bool(shared_episodes)
        self._group_size = self.E // len(seeds)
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
        self.agent_scan = np.full((E, N, N_BINS), MAX_RANGE)  #: the other agents' part of clean_scan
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
            entropy = self._group_entropy[e // self._group_size if self.shared else 0]
            rng = np.random.default_rng([entropy, stream, int(self.episode[e])])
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
        old_pos, old_th = self.pos, self.theta  # replaced (never written in place) below
        cos_th, sin_th = np.cos(old_th), np.sin(old_th)
        # Pairwise offsets of the current poses, shared by t_social and the turn test.
        d, dist2 = _pair_offsets(old_pos)

        # The commanded arc once: the obstacle sweep uses its first taus (the same times).
        ego = _arc(v_cmd, om_cmd, SOCIAL_TAUS)
        t_social = self._ttc_agents(v_cmd, om_cmd, d, dist2, cos_th, sin_th, ego)
        stop = (t_social < STOP_TTC) | (self._ttc_agent_points(v_cmd, om_cmd, ego) < STOP_TTC)
        clearance = self._static_clearance(old_pos)
        stop |= self._sweep_touches_static(v_cmd, ego, old_pos, old_th, cos_th, sin_th, clearance, stop)

        # Velocity limits: angular at +-w_accW; linear up at w_accV, down at DECEL.
        dv_up, dv_dn = w[..., P.ACC_V] * DT, DECEL * DT
        v_new = np.where(v_cmd > self.v, np.minimum(v_cmd, self.v + dv_up), np.maximum(v_cmd, self.v - dv_dn))
        dom = w[..., P.ACC_W] * DT
        om_new = _clip(om_cmd, self.om - dom, self.om + dom)
        # A turn that would swing a corner into something fires the emergency stop as well and
        # is held: the robot halts (v = omega = 0) instead of touching. A straight move is stopped
        # only if its own 1 s sweep touches something, so a robot can always creep or back away
        # from what it faces unless it is boxed in at both ends.
        # Unless a turn is held, the robots move with these velocities: the exact static tests
        # of the turns (current position, new heading) and of the moves (new pose) run as one
        # batch; a held turn redoes its robot's move test below.
        v_move = np.where(stop, 0.0, v_new)
        new_pos, new_th = _pose_after(old_pos, old_th, v_move, om_new)
        turning = np.abs(_wrap(new_th - old_th)) > 1e-12
        near = turning & (clearance < ROBOT_HALF * math.sqrt(2) + 0.02)
        cand = _may_touch(clearance, v_move)
        blocked = np.zeros((E, N), bool)
        static_hit = np.zeros((E, N), bool)  # the new pose touches a segment
        e_t, i_t = _nonzero(near)
        e_m, i_m = _nonzero(cand)
        if len(e_t) + len(e_m):
            hit = self._overlaps_static(np.concatenate([e_t, e_m]),
                                        np.concatenate([old_pos[e_t, i_t], new_pos[e_m, i_m]]),
                                        np.concatenate([new_th[e_t, i_t], new_th[e_m, i_m]]))
            blocked[e_t, i_t] = hit[: len(e_t)]
            static_hit[e_m, i_m] = hit[len(e_t):]
        blocked |= self._turn_blocked_by_robots(new_th, turning, d, dist2, held=blocked)
        if blocked.any():
            om_new = np.where(blocked, 0.0, om_new)
            stop |= blocked
            v_move = np.where(stop, 0.0, v_new)
            new_pos, new_th = _pose_after(old_pos, old_th, v_move, om_new)
            cand = _may_touch(clearance, v_move)
            static_hit &= ~blocked
            e, i = _nonzero(cand & blocked)
            if len(e):
                static_hit[e, i] = self._overlaps_static(e, new_pos[e, i], new_th[e, i])
        v_new = v_move
        collision, d_new, dist2_new = self._resolve_collisions(old_pos, old_th, new_pos, new_th, static_hit)
        if collision.any():
            v_new = np.where(collision, 0.0, v_new)
        self.pos, self.theta = new_pos, new_th
        self.v, self.om = v_new, om_new

        # Waypoints and the distance reward.
        wp_xy = self._waypoint_xy()
        d_wp = _norm(wp_xy - new_pos)
        delta = d_wp - self.prev_d
        r_wd = -np.sign(delta) * np.sqrt(np.abs(delta) / DT / w[..., P.MAX_V])
        reached = d_wp < WAYPOINT_RADIUS
        if reached.any():
            self._advance_waypoints(reached)
            wp_xy = self._waypoint_xy()
            d_wp = _norm(wp_xy - new_pos)
        self.prev_d = d_wp

        self.clean_scan = self._scan(pair=(d_new, dist2_new))
        parts = {
            "base": np.full((E, N), R_BASE),
            "waypointDist": r_wd,
            "waypoint": reached.astype(np.float64),
            "stop": np.where(stop | collision, w[..., P.STOP], 0.0),
            "social": np.where(t_social < w[..., P.SOCIAL_LIMIT], w[..., P.SOCIAL], 0.0),
        }
        reward = parts["base"] + 0.1 * parts["waypointDist"] + parts["waypoint"] + parts["stop"] + parts["social"]
        dpos = new_pos - old_pos
        obs = self._observe(dpos, _wrap(new_th - old_th), old_th, cs=(cos_th, sin_th), wp_xy=wp_xy)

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

    def _env_layout(self):
        """Per environment ``(E, 1, 2)`` origin and ``(E, 1)`` nx, ny, cell offset of its layout
        (kept until ``layout_id`` changes)."""
        c = getattr(self, "_env_layout_cache", None)
        if c is None or c[0] is not self.world or c[1].shape != self.layout_id.shape or not (c[1] == self.layout_id).all():
            w, lid = self.world, self.layout_id[:, None]
            c = (w, self.layout_id.copy(), (w.origin[lid], w.nx[lid], w.ny[lid], w.cell_offset[lid]))
            self._env_layout_cache = c
        return c[2]

    def _waypoint_distance(self) -> np.ndarray:
        return _norm(self._waypoint_xy() - self.pos)

    def _waypoint_xy(self) -> np.ndarray:
        origin, _, ny, _ = self._env_layout()
        ix, iy = np.divmod(self.wp_node, ny)
        return origin + (_stack_last([ix, iy]) + 0.5) * CELL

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

    def _observe(self, dpos, dth, old_th=None, draw_noise: bool = True, cs=None, wp_xy=None) -> np.ndarray:
        """``cs``: ``(cos, sin)`` of ``old_th`` and ``wp_xy``: :meth:`_waypoint_xy`, if known."""
        E, N = self.E, self.N
        old_th = self.theta if old_th is None else old_th
        if draw_noise:
            # Fixed shapes every step: the noise stream never depends on w or on events.
            B = 1 if self.shared else E
            draws = [(rng.normal(0.0, SCAN_NOISE, (B, N, N_BINS)), rng.normal(1.0, SCALE_NOISE, (B, N, 6)),
                      rng.normal(0.0, PHI_NOISE, (B, N))) for rng in self.noise_rngs]
            # Each group draws what a shared env of its own seed would, repeated over its envs.
            self._noise = draws[0] if len(draws) == 1 else tuple(
                np.repeat(np.concatenate(parts), self._group_size, axis=0) for parts in zip(*draws))
        n_scan, n_scale, n_phi = self._noise
        obs = np.empty((E, N, OBS_DIM), dtype=np.float32)
        obs[..., :18] = _clip(self.clean_scan + n_scan, 0.0, MAX_RANGE)
        c, s = (np.cos(old_th), np.sin(old_th)) if cs is None else cs
        local_dx = (dpos[..., 0] * c + dpos[..., 1] * s) / DT
        local_dy = (-dpos[..., 0] * s + dpos[..., 1] * c) / DT
        rate = dth / DT
        raw = _stack_last([self.v, self.om, local_dx, local_dy, np.cos(rate), np.sin(rate)])
        np.multiply(raw, n_scale, out=obs[..., 18:24])  # float64 product, rounded to float32
        rel = (self._waypoint_xy() if wp_xy is None else wp_xy) - self.pos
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
