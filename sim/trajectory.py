"""Recorded rollouts: the versioned on-disk format and the SPEC §9 overlay series.

A :class:`Trajectory` holds, for T steps and N agents: poses (T+1, N, 3), velocities, reward
components (in the order of :data:`sim.env.REWARD_PARTS`), stop and collision flags,
t_social and the current waypoint, plus the layout name/seed, env seed and every agent's w.
Everything that any metric needs is in it, so metrics for another w are recomputed
afterwards (:func:`overlay_series`, :func:`oracle_metrics`).

File format: ``numpy.savez_compressed`` with a ``format`` field; version 1. A 10-agent,
500-step trajectory is about 60 KB.
"""
from __future__ import annotations

import io
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from sim import params as P
from sim.env import DT, REWARD_PARTS, T_SOCIAL_MAX
from sim.errors import TrajectoryFormatError

FORMAT = "prefnav-trajectory"
VERSION = 1


@dataclass
class Trajectory:
    layout: str
    layout_seed: int
    env_seed: int
    w: np.ndarray  # (N, 7)
    poses: np.ndarray  # (T+1, N, 3) x, y, heading
    v: np.ndarray  # (T, N) linear velocity after the step
    omega: np.ndarray  # (T, N)
    parts: np.ndarray  # (T, N, 5) reward components, REWARD_PARTS order
    stop: np.ndarray  # (T, N) bool
    collision: np.ndarray  # (T, N) bool
    t_social: np.ndarray  # (T, N) seconds, capped at T_SOCIAL_MAX
    waypoints: np.ndarray  # (T+1, N, 2) current waypoint at each pose
    controller: str = ""
    dt: float = DT

    @property
    def steps(self) -> int:
        return int(self.v.shape[0])

    @property
    def n_agents(self) -> int:
        return int(self.v.shape[1])

    def part(self, name: str) -> np.ndarray:
        return self.parts[..., REWARD_PARTS.index(name)]

    def reward(self) -> np.ndarray:
        """Per-step, per-agent reward ``(T, N)`` (SPEC §4)."""
        return (self.part("base") + 0.1 * self.part("waypointDist") + self.part("waypoint")
                + self.part("stop") + self.part("social"))

    # ---------------------------------------------------------- file format

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        arrays = {f.name: getattr(self, f.name) for f in fields(self)}
        arrays["poses"] = arrays["poses"].astype(np.float32)
        arrays["waypoints"] = arrays["waypoints"].astype(np.float32)
        for k in ("v", "omega", "parts", "t_social"):
            arrays[k] = arrays[k].astype(np.float32)
        np.savez_compressed(buf, format=FORMAT, version=VERSION, **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Trajectory":
        try:
            z = np.load(io.BytesIO(data), allow_pickle=False)
        except Exception as exc:  # noqa: BLE001 - any unreadable payload is a format error
            raise TrajectoryFormatError(f"not a trajectory file: {exc}") from None
        if "format" not in z or str(z["format"]) != FORMAT:
            raise TrajectoryFormatError("not a prefnav trajectory file")
        if int(z["version"]) != VERSION:
            raise TrajectoryFormatError(f"trajectory format version {int(z['version'])}; this code reads {VERSION}")
        kw = {}
        for f in fields(cls):
            val = z[f.name]
            if f.name in ("layout", "controller"):
                val = str(val)
            elif f.name in ("layout_seed", "env_seed"):
                val = int(val)
            elif f.name == "dt":
                val = float(val)
            kw[f.name] = val
        return cls(**kw)

    def save(self, path: str | Path) -> None:
        Path(path).write_bytes(self.to_bytes())

    @classmethod
    def load(cls, path: str | Path) -> "Trajectory":
        return cls.from_bytes(Path(path).read_bytes())


# ---------------------------------------------------------- derived numbers

def waypoint_dist_at(traj: Trajectory, max_v: float) -> np.ndarray:
    """r_waypointDist ``(T, N)`` recomputed for another w_maxV (it scales as 1/sqrt(w_maxV))."""
    return traj.part("waypointDist") * np.sqrt(traj.w[None, :, P.MAX_V] / max_v)


def social_time_score(t_social: np.ndarray) -> np.ndarray:
    """r_socialTimeScore = -max(0, 1 - t_social / 4) (SPEC §9)."""
    return -np.maximum(0.0, 1.0 - np.asarray(t_social) / 4.0)


def overlay_series(traj: Trajectory) -> dict[str, np.ndarray]:
    """The numbers participants see (SPEC §9), per step.

    Per agent ``(T, N)``: ``v`` (m/s), ``omega`` (rad/s), ``r_stop`` (-1 on a stop or collision,
    i.e. w_stop = -1), ``t_social`` (s). Cumulative over agents and steps so far ``(T,)``:
    ``cum_waypointDist`` (with w_maxV = 1), ``cum_stop`` (w_stop = -1), ``cum_socialTimeScore``.
    Also ``min_t_social`` ``(T,)``: the shortest t_social of any agent at that step.
    """
    r_stop = -(traj.stop | traj.collision).astype(np.float64)
    wd = waypoint_dist_at(traj, 1.0)
    sts = social_time_score(traj.t_social)
    return {
        "v": traj.v.astype(np.float64),
        "omega": traj.omega.astype(np.float64),
        "r_stop": r_stop,
        "t_social": traj.t_social.astype(np.float64),
        "min_t_social": traj.t_social.min(axis=1).astype(np.float64),
        "cum_waypointDist": np.cumsum(wd.sum(axis=1)),
        "cum_stop": np.cumsum(r_stop.sum(axis=1)),
        "cum_socialTimeScore": np.cumsum(sts.sum(axis=1)),
    }


def oracle_metrics(traj: Trajectory) -> dict[str, float]:
    """SPEC §8 metrics, with w_maxV = 1, w_socialLimit = 4, w_social = -1 whatever w ran."""
    r_wd = float(waypoint_dist_at(traj, 1.0).sum())
    r_social = float(-(traj.t_social < 4.0).sum())
    return {"waypointDist": r_wd, "social": r_social, "mixed": r_wd + 10.0 * r_social}


def summary(traj: Trajectory) -> dict[str, float]:
    """The ``prefnav sim rollout --json`` summary (per agent = divided by the agent count)."""
    n = traj.n_agents
    return {
        "mean_speed": float(np.abs(traj.v).mean()),
        "mean_abs_angular": float(np.abs(traj.omega).mean()),
        "waypoints_per_agent": float(traj.part("waypoint").sum() / n),
        "stops_per_agent": float((traj.stop & ~traj.collision).sum() / n),
        "collisions_per_agent": float(traj.collision.sum() / n),
        "mean_t_social": float(traj.t_social.mean()),
        "min_t_social": float(traj.t_social.min()),
        "score": float(traj.reward().sum()),
    }


assert T_SOCIAL_MAX == 4.0  # social_time_score and the oracle's limit assume the 4 s cap
