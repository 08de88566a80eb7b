"""Judges of trajectory pairs: the metric oracle of SPEC §8 and a synthetic participant.

A *judge* looks at two recorded trajectories (the two sides of one query, rendered from the
same environment seed: same starts, waypoints and noise) and says which it prefers. Every
judge has the same two methods:

- ``utility_of(traj) -> float``: how much it likes one trajectory;
- ``prefer(traj_a, traj_b, rng=None, temperature=None) -> bool``: True when it prefers
  ``traj_a``; a Bradley-Terry draw ``P(a) = 1 / (1 + exp((u_b - u_a) / temperature))``
  (``temperature = 0``: the higher utility wins, a tie goes to a fair coin, or to ``a``
  without ``rng``).

:class:`MetricOracle` is the noiseless oracle of the Fig. 5 experiment: its utility is one of
the SPEC §8 totals (:func:`sim.trajectory.oracle_metrics`, recomputed with w_maxV = 1,
w_socialLimit = 4, w_social = -1 whatever w ran). :class:`SyntheticParticipant` has a hidden
utility of trajectory features (:func:`trajectory_features`) and judges with Bradley-Terry
noise, to dry-run studies (the server's bots). :class:`PairRenderer` turns parameter pairs
into judged preferences: one batched rollout per call, one env seed for all rows.

Only :mod:`sim` and :mod:`preference` are imported; the controller is passed in (the shipped
policy or :class:`sim.scripted.ScriptedController`).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sim.bank import World
from sim.env import seed_list
from sim.rollout import rollout
from sim.trajectory import Trajectory, oracle_metrics, social_time_score

from preference.synthetic import choose
from preference.validation import check_params

METRICS = ("waypointDist", "social", "mixed")
"""The SPEC §8 oracle metrics: R_waypointDist, R_social, R_mixed = R_waypointDist + 10 R_social."""
ORACLE_AGENTS = 5
"""N_agents of the oracle experiment (SPEC §8)."""
ORACLE_STEPS = 500
"""T of the oracle experiment (SPEC §8)."""
FEATURES = ("speed", "cruise", "turning", "social", "stops")
"""Names of :func:`trajectory_features`, in order."""


def series_features(v, omega, t_social, stopped) -> dict[str, float]:
    """The features a synthetic participant's utility reads, averaged over agents and steps.

    From per-step series (any shape, e.g. ``(T, N)``): linear velocity ``v``, angular velocity
    ``omega``, ``t_social`` (s) and ``stopped`` (emergency stop or collision). The same numbers
    a participant sees (SPEC §9 overlays), so bots voting over HTTP use this too.

    - ``speed``: mean ``|v|`` (m/s), slow-downs and waits included;
    - ``cruise``: the 90th percentile of ``|v|`` (m/s): the pace it goes at when it goes
      (about w_maxV in open space, whatever the crowd makes of the mean);
    - ``turning``: mean ``|omega|`` (rad/s): how much it changes direction;
    - ``social``: mean r_socialTimeScore = ``-max(0, 1 - t_social / 4)`` (SPEC §9), in
      [-1, 0]; 0 means it never came within 4 s of another agent (it keeps its distance);
    - ``stops``: fraction of agent-steps with an emergency stop or a collision.
    """
    speed = np.abs(np.asarray(v, dtype=np.float64))
    return {
        "speed": float(speed.mean()),
        "cruise": float(np.percentile(speed, 90)),
        "turning": float(np.abs(np.asarray(omega, dtype=np.float64)).mean()),
        "social": float(social_time_score(np.asarray(t_social, dtype=np.float64)).mean()),
        "stops": float(np.asarray(stopped, dtype=bool).mean()),
    }


def trajectory_features(traj: Trajectory) -> dict[str, float]:
    """:func:`series_features` of a recorded trajectory."""
    return series_features(traj.v, traj.omega, traj.t_social, traj.stop | traj.collision)


def _prefer(u_a: float, u_b: float, rng: np.random.Generator | None, temperature: float) -> bool:
    if temperature == 0.0 and rng is None:
        return bool(u_a >= u_b)
    if rng is None:
        raise ValueError("a noisy judgement (temperature > 0) needs rng")
    return bool(choose(u_a, u_b, rng, temperature))


class MetricOracle:
    """SPEC §8: prefers the trajectory with the higher total metric (noiseless by default).

    Args:
        metric: ``waypointDist``, ``social`` or ``mixed``.
        temperature: default Bradley-Terry temperature of :meth:`prefer` (0: no noise).
    """

    def __init__(self, metric: str, temperature: float = 0.0):
        if metric not in METRICS:
            raise ValueError(f"unknown oracle metric {metric!r}; choose one of {', '.join(METRICS)}")
        if not temperature >= 0.0:
            raise ValueError(f"temperature must be >= 0, got {temperature!r}")
        self.metric = metric
        self.temperature = float(temperature)

    def __repr__(self) -> str:
        return f"MetricOracle({self.metric!r}, temperature={self.temperature})"

    def utility_of(self, traj: Trajectory) -> float:
        """The SPEC §8 total of this trajectory (all agents, all steps)."""
        return oracle_metrics(traj)[self.metric]

    def prefer(self, traj_a: Trajectory, traj_b: Trajectory, rng: np.random.Generator | None = None,
               temperature: float | None = None) -> bool:
        """True when ``traj_a`` has the higher metric (a tie: a fair coin from ``rng``, else a)."""
        t = self.temperature if temperature is None else float(temperature)
        return _prefer(self.utility_of(traj_a), self.utility_of(traj_b), rng, t)


@dataclass(frozen=True)
class SyntheticParticipant:
    """A hidden utility of :func:`trajectory_features`, judged with Bradley-Terry noise.

    ``u = speed_term + turning_weight * turning + social_weight * social + stop_weight * stops``
    where ``speed_term = speed_weight * f[speed_feature]`` when ``speed_target`` is None (more
    is better), else ``-speed_weight * (f[speed_feature] - speed_target)^2`` (a preferred pace).
    The weights of the named participants (:meth:`named`) put the utility differences between
    trajectories of different w at about 0.3 to 3 (measured on the cafe, 10 agents, scripted
    controller), so a temperature of 1 is a fairly consistent person.
    """

    name: str = "custom"
    speed_weight: float = 0.0
    speed_target: float | None = None
    speed_feature: str = "speed"
    turning_weight: float = 0.0
    social_weight: float = 0.0
    stop_weight: float = 0.0
    temperature: float = 1.0

    def __post_init__(self):
        if not self.temperature >= 0.0:
            raise ValueError(f"temperature must be >= 0, got {self.temperature!r}")
        if self.speed_feature not in ("speed", "cruise"):
            raise ValueError(f"speed_feature must be 'speed' or 'cruise', got {self.speed_feature!r}")

    @classmethod
    def named(cls, name: str, temperature: float = 1.0) -> "SyntheticParticipant":
        """One of :data:`PARTICIPANTS`: ``speedy``, ``cautious`` or ``cafe``."""
        try:
            params = PARTICIPANTS[name]
        except KeyError:
            raise ValueError(f"unknown synthetic participant {name!r}; choose one of "
                             f"{', '.join(PARTICIPANTS)}") from None
        return cls(name=name, temperature=temperature, **params)

    def to_dict(self) -> dict:
        return asdict(self)

    def utility_of(self, traj: Trajectory) -> float:
        """The hidden utility of one trajectory."""
        return self.utility_of_features(trajectory_features(traj))

    def utility_of_features(self, f: dict[str, float]) -> float:
        """The hidden utility of :func:`series_features`."""
        x = f[self.speed_feature]
        if self.speed_target is None:
            speed = self.speed_weight * x
        else:
            speed = -self.speed_weight * (x - self.speed_target) ** 2
        return float(speed + self.turning_weight * f["turning"] + self.social_weight * f["social"]
                     + self.stop_weight * f["stops"])

    def prefer(self, traj_a: Trajectory, traj_b: Trajectory, rng: np.random.Generator | None = None,
               temperature: float | None = None) -> bool:
        """A Bradley-Terry judgement on the hidden utility: True when ``traj_a`` wins."""
        t = self.temperature if temperature is None else float(temperature)
        if not t >= 0.0:
            raise ValueError(f"temperature must be >= 0, got {t!r}")
        return _prefer(self.utility_of(traj_a), self.utility_of(traj_b), rng, t)


PARTICIPANTS: dict[str, dict] = {
    # Wants to get there: a higher mean speed is better, stops cost time; does not mind
    # coming close to others.
    "speedy": dict(speed_weight=8.0, turning_weight=-0.5, social_weight=0.0, stop_weight=-5.0),
    # Slow (cruising at 0.5 m/s), smooth, keeps well away from others, dislikes stops.
    "cautious": dict(speed_weight=15.0, speed_target=0.5, speed_feature="cruise",
                     turning_weight=-3.0, social_weight=15.0, stop_weight=-15.0),
    # The cafe study's imagined participant: cruises close to a relaxed walking pace for a
    # robot among tables, 0.9 m/s (people walk 1.2-1.4 m/s; w_maxV caps the robot at 1.2),
    # few direction changes, keeps its distance from the other robots, few stops.
    "cafe": dict(speed_weight=15.0, speed_target=0.9, speed_feature="cruise",
                 turning_weight=-3.0, social_weight=10.0, stop_weight=-10.0),
}
"""Named synthetic participants: keyword arguments of :class:`SyntheticParticipant`."""


class PairRenderer:
    """Renders parameters on one layout with one controller (``n_agents`` all at one w).

    Args:
        world: a :class:`sim.bank.World` or a layout name (built once, ``World.named``).
        controller: anything with ``act`` and ``initial_hidden`` (policy or scripted).
        n_agents, steps: SPEC §8's 5 agents and 500 steps by default.
    """

    def __init__(self, world: World | str, controller, *, n_agents: int = ORACLE_AGENTS,
                 steps: int = ORACLE_STEPS):
        self.world = World.named(world) if isinstance(world, str) else world
        self.controller = controller
        self.n_agents = int(n_agents)
        self.steps = int(steps)

    @property
    def layout(self) -> str:
        return self.world.layouts[0].layout.name

    def render(self, W, seed) -> list[Trajectory]:
        """One trajectory per row of ``W: (n, 7)`` in one rollout, all from env seed ``seed``, or
        with a list of G seeds, G consecutive groups of rows each from its own (``sim.rollout``)."""
        W = check_params(W, what="W")
        return rollout(self.world, self.controller, W, n_agents=self.n_agents, steps=self.steps,
                       seed=int(seed) if np.ndim(seed) == 0 else seed_list(seed))

    def render_pairs(self, pairs, seed) -> list[tuple[Trajectory, Trajectory]]:
        """Both sides of every pair ``(w1, w2)`` in one batched rollout: all from the one env
        seed ``seed``, or, when ``seed`` is a list of one seed per pair, each pair from its own
        (the two sides of a pair always share starts, waypoints and noise)."""
        w1, w2 = _split_pairs(pairs)
        n = len(w1)
        if np.ndim(seed) == 0:
            trajs = self.render(np.concatenate([w1, w2]), seed)
            return list(zip(trajs[:n], trajs[n:]))
        seeds = seed_list(seed)  # refuses floats and empty lists, as rollout does
        if len(seeds) != n:
            raise ValueError(f"{len(seeds)} seeds for {n} pairs: give one seed, or one per pair")
        # Pair i is rows 2i and 2i + 1: rollout's group i of two environments, seeded seeds[i].
        trajs = self.render(np.stack([w1, w2], axis=1).reshape(2 * n, -1), seeds)
        return list(zip(trajs[0::2], trajs[1::2]))

    def judge(self, judge, pairs, seed, rng: np.random.Generator | None = None,
              temperature: float | None = None):
        """Render ``pairs`` (one seed, or one per pair: :meth:`render_pairs`) and let ``judge`` choose.

        Returns:
            ``(w_win, w_lose, first_won)``: ``(n, 7)``, ``(n, 7)`` and ``(n,)`` bool.
        """
        w1, w2 = _split_pairs(pairs)
        rendered = self.render_pairs(np.stack([w1, w2], axis=1), seed)
        first = np.array([judge.prefer(a, b, rng, temperature) for a, b in rendered], dtype=bool)
        win = np.where(first[:, None], w1, w2)
        lose = np.where(first[:, None], w2, w1)
        return win, lose, first


def _split_pairs(pairs) -> tuple[np.ndarray, np.ndarray]:
    arr = np.asarray([np.stack([np.asarray(a, float), np.asarray(b, float)]) for a, b in pairs]) \
        if not isinstance(pairs, np.ndarray) else np.asarray(pairs, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1] != 2:
        raise ValueError(f"pairs must be n pairs (w1, w2) of 7 numbers, got shape {arr.shape}")
    return check_params(arr[:, 0], what="w1"), check_params(arr[:, 1], what="w2")


class MetricEvaluator:
    """SPEC §8 metrics of parameters on a fixed set of evaluation seeds, cached per (w, seed).

    The metric of w is the mean over ``seeds`` of the total over all agents and steps.
    All three metrics come from the same trajectories, so asking for another metric of an
    evaluated w costs nothing. Uncached rows are rendered in one rollout per seed.
    """

    def __init__(self, renderer: PairRenderer, seeds):
        self.renderer = renderer
        self.seeds = [int(s) for s in seeds]
        if not self.seeds:
            raise ValueError("MetricEvaluator needs at least one seed")
        self._cache: dict[tuple[bytes, int], dict[str, float]] = {}
        self.rollout_calls = 0

    def metrics(self, W) -> dict[str, np.ndarray]:
        """``{metric: (n,)}`` mean over the seeds, for every SPEC §8 metric."""
        W = check_params(W, what="W")
        keys = [np.ascontiguousarray(w).tobytes() for w in W]
        for seed in self.seeds:
            todo, seen = [], set()
            for i, k in enumerate(keys):
                if (k, seed) not in self._cache and k not in seen:
                    todo.append(i)
                    seen.add(k)
            if todo:
                trajs = self.renderer.render(W[todo], seed)
                self.rollout_calls += 1
                for i, traj in zip(todo, trajs):
                    self._cache[(keys[i], seed)] = oracle_metrics(traj)
        return {m: np.array([np.mean([self._cache[(k, s)][m] for s in self.seeds]) for k in keys])
                for m in METRICS}

    def metric(self, W, metric: str) -> np.ndarray:
        if metric not in METRICS:
            raise ValueError(f"unknown oracle metric {metric!r}; choose one of {', '.join(METRICS)}")
        return self.metrics(W)[metric]
