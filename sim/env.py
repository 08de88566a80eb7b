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

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from sim import params as P
from sim.bank import World
from sim.geometry import squares_overlap, squares_overlap_cs
from sim.world import CELL, MAX_RANGE, N_ANGLES, N_BINS, ROBOT_HALF

try:  # the clip ufunc itself: np.clip's result, without its Python-level argument handling
    from numpy._core.umath import clip as _clip
except ImportError:  # pragma: no cover - numpy < 2
    _clip = np.clip
_nonzero = np.ndarray.nonzero  #: ``np.nonzero`` of an array, without the dispatch overhead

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
_RAY_OFFSETS = np.linspace(-1.0, 1.0, AGENT_RAYS)
SPAWN_SEPARATION = 1.0
SPAWN_JITTER = 0.03  #: uniform jitter (m) of a spawn around its cell centre, per axis
#: min clearance of a spawn cell: the square's half-diagonal (any heading) plus the jitter
SPAWN_CLEARANCE = ROBOT_HALF * math.sqrt(2) + SPAWN_JITTER * math.sqrt(2) + 0.01
SCAN_EXACT_SPREAD = 0.3  #: table cells disagreeing by more (m) -> the exact bin instead (see _scan)
BIN_CENTERS = np.deg2rad(-180.0 + 20.0 * (np.arange(N_BINS) + 0.5))
_BIN_COS, _BIN_SIN = np.cos(BIN_CENTERS), np.sin(BIN_CENTERS)
_BIN_START = (20 * np.arange(N_BINS) + 180) % 360  #: first ray of each bin relative to the heading (deg)
#: scan table corners of a bilinear lookup: x steps (times ny * N_ANGLES) and y offsets
_CORNER_X = np.array([0, 1, 0, 1]).reshape(4, 1, 1, 1)
_CORNER_Y = np.array([0, 0, 1, 1]).reshape(4, 1, 1, 1) * N_ANGLES

#: t_social sweep times: 0.1 s steps up to the stop threshold, 0.2 s beyond (s)
SOCIAL_TAUS = np.concatenate([np.arange(1, 11) * 0.1, 1.0 + np.arange(1, 16) * 0.2])
#: obstacle TTC sweep times (s): the first of SOCIAL_TAUS (the sweeps share one arc)
_OBSTACLE_TAUS = np.arange(1, int(round(STOP_TTC / TTC_STEP)) + 1) * TTC_STEP
assert np.array_equal(_OBSTACLE_TAUS, SOCIAL_TAUS[: len(_OBSTACLE_TAUS)])

_SIGNS = np.array([-1.0, 1.0]).reshape(2, 1, 1, 1)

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
    a = _clip(action, -1.0, 1.0)
    v = V_MIN + (a[..., 0] + 1.0) * 0.5 * (w[..., P.MAX_V] - V_MIN)
    om = a[..., 1] * w[..., P.MAX_W]
    return v, om


def arc_poses(v: np.ndarray, om: np.ndarray, taus: np.ndarray):
    """Poses relative to the start after moving on (v, omega) for times ``taus``: ``(..., T)``."""
    v, om = np.asarray(v, dtype=np.float64), np.asarray(om, dtype=np.float64)
    x, y, th = _arc(v, om, taus)[:3]
    return x, y, th


def _arc(v: np.ndarray, om: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """:func:`arc_poses` plus ``cos(th)``, ``sin(th)`` of its headings, stacked:
    ``(5, ..., T)`` = ``x, y, th, c, s``."""
    v, om = v[..., None], om[..., None]
    out = np.empty((5,) + np.broadcast_shapes(v.shape, om.shape, np.shape(taus)))
    x, y, th, c, s = out
    np.multiply(om, taus, out=th)
    np.cos(th, out=c)
    np.sin(th, out=s)
    small = np.abs(om) < 1e-6
    if not small.any():  # the usual case: no straight-line branch (same values as below)
        r = v / om
        np.multiply(r, s, out=x)
        np.multiply(r, 1.0 - c, out=y)
        return out
    safe = np.where(small, 1.0, om)
    r = v / safe
    x[...] = np.where(small, v * taus, r * s)
    y[...] = np.where(small, 0.5 * v * om * taus**2, r * (1.0 - c))
    return out


def seed_list(seed: int | Sequence[int]) -> list[int]:
    """One integer seed, or a non-empty sequence of them (one per group of envs), as a list."""
    arr = np.atleast_1d(np.asarray(seed))
    if arr.ndim != 1 or arr.size == 0 or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"seed must be an integer or a non-empty sequence of integers, got {seed!r}")
    return [int(x) for x in arr]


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


def _pose_after(pos: np.ndarray, th: np.ndarray, v: np.ndarray, om: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose after one step at ``(v, om)``: the move follows the mid-step heading."""
    mid = th + 0.5 * om * DT
    return pos + (v * DT)[..., None] * _stack_last([np.cos(mid), np.sin(mid)]), _wrap(th + om * DT)


def _may_touch(clearance: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Robots whose square, moving at ``v`` for a step, may reach a segment (``clearance``:
    :meth:`NavEnv._static_clearance` of the current positions): the exact test's candidates."""
    return clearance < np.abs(v) * DT + ROBOT_HALF * math.sqrt(2) + 1e-3


def _stack_last(arrays) -> np.ndarray:
    """``np.stack(arrays, axis=-1)`` (the same array) with less call overhead."""
    return np.concatenate([a[..., None] for a in arrays], axis=-1)


def _pair_offsets(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``d[e, i, j] = pos_j - pos_i`` ``(E, N, N, 2)`` and its squared length ``(E, N, N)``, with
    ``inf`` on the diagonal (an agent is never its own neighbour)."""
    d = pos[:, None, :, :] - pos[:, :, None, :]
    d2 = d * d
    dist2 = d2[..., 0] + d2[..., 1]  # np.sum(d * d, axis=-1), without a reduction's overhead
    n = pos.shape[1]
    dist2.reshape(len(pos), n * n)[:, :: n + 1] = np.inf
    return d, dist2


def _norm(x: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(x, axis=-1)`` (the same operations, so the same bits), without its overhead."""
    return np.sqrt(np.add.reduce(x * x, axis=-1))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _wrap_large(a: np.ndarray) -> np.ndarray:
    """:func:`_wrap`, bit for bit, faster on large arrays within two turns of the range.

    numpy's float remainder is ``m = fmod(y, b)``, plus ``b`` when ``m < 0``, and ``+0.0`` when
    ``m == 0``. For ``-b <= y < 2 b`` that is ``y + b`` (y < 0), ``y - b`` (y >= b, exact) or
    ``y`` (fmod is exact): the selects below, without the slow libm call.
    """
    y = a + math.pi
    if y.size < 4096 or not (y.min() >= -2 * math.pi and y.max() < 4 * math.pi):
        return y % (2 * math.pi) - math.pi
    two_pi = 2 * math.pi
    return np.where(y < 0.0, y + two_pi, np.where(y >= two_pi, y - two_pi, y)) - math.pi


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
