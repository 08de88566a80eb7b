"""The reference controllers of the speed-reward experiment, beside the policy.

Both start from :class:`sim.scripted.ScriptedController`. ``Capped`` reads only the observation,
like a policy; ``Brake`` also reads the simulator's own t_social (the other agents' true
positions and velocities), so it shows what perceiving the others makes possible.
"""
from __future__ import annotations

import numpy as np

from sim import params as P
from sim.env import SOCIAL_TAUS, STOP_TTC, V_MIN, NavEnv, _arc, _pair_offsets, command_to_velocity
from sim.scripted import ScriptedController

#: Fractions of the scripted speed command ``Brake`` tries, fastest first.
BRAKE_FACTORS = (1.0, 0.75, 0.5, 0.25, 0.0)


def speed_to_action(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The action's linear part that commands speed ``v`` at ``w`` (inverse of SPEC §2's map)."""
    max_v = w[..., P.MAX_V]
    return 2.0 * (v - V_MIN) / (max_v - V_MIN) - 1.0


class Capped(ScriptedController):
    """The scripted controller with its forward speed at most ``cap`` m/s (one cap per
    environment row: ``cap`` is ``(B,)``), so one batch holds every cap of a w."""

    def __init__(self, cap):
        self.cap = np.asarray(cap, dtype=np.float64)
        self.name = "scripted@cap"

    def act(self, obs, w, hidden=None, deterministic: bool = True):
        a, hidden = super().act(obs, w, hidden)
        w = np.broadcast_to(w, obs.shape[:-1] + (P.DIM,))
        cap = self.cap.reshape(self.cap.shape + (1,) * (a.ndim - 1 - self.cap.ndim))
        v = np.minimum(command_to_velocity(a, w)[0], cap)
        a = a.copy()
        a[..., 0] = np.clip(speed_to_action(v, w), -1.0, 1.0)
        return a, hidden


def commanded_outcome(env: NavEnv, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t_social, stop)``, each ``(E, N)``, that ``env.step(action)`` would compute now.

    The same calls as :meth:`NavEnv.step`'s first lines, kept here rather than made a method of
    the simulator: any edit of ``sim/`` changes its source digest (``sim.version``), which would
    mark every committed result as made on another simulator.
    """
    v_cmd, om_cmd = command_to_velocity(np.asarray(action, dtype=np.float64).reshape(env.E, env.N, 2), env.w)
    d, dist2 = _pair_offsets(env.pos)
    cos_th, sin_th = np.cos(env.theta), np.sin(env.theta)
    ego = _arc(v_cmd, om_cmd, SOCIAL_TAUS)
    t_social = env._ttc_agents(v_cmd, om_cmd, d, dist2, cos_th, sin_th, ego)
    stop = (t_social < STOP_TTC) | (env._ttc_agent_points(v_cmd, om_cmd, ego) < STOP_TTC)
    clearance = env._static_clearance(env.pos)
    stop |= env._sweep_touches_static(v_cmd, ego, env.pos, env.theta, cos_th, sin_th, clearance, stop)
    return t_social, stop


class Brake(ScriptedController):
    """The scripted command, slowed to the fastest of ``BRAKE_FACTORS`` (then a slow reverse)
    that fires no emergency stop and keeps t_social at or above w_socialLimit; failing that,
    the fastest that fires no stop; failing that, the one with the largest t_social. It sees
    what the simulator sees (``act_env``), so it is a reference, not a deployable controller."""

    name = "brake"

    def act_env(self, env: NavEnv, obs: np.ndarray, w: np.ndarray) -> np.ndarray:
        a, _ = super().act(obs, w)
        v = command_to_velocity(a, w)[0]
        cands = []
        for f in BRAKE_FACTORS:
            c = a.copy()
            c[..., 0] = np.where(v > 0, speed_to_action(v * f, w), a[..., 0])
            cands.append(c)
        back = a.copy()
        back[..., 0] = speed_to_action(np.full(v.shape, 0.5 * V_MIN), w)
        cands.append(back)
        outcomes = [commanded_outcome(env, c) for c in cands]
        limit = w[..., P.SOCIAL_LIMIT]
        out = a.copy()
        best_t = np.full(v.shape, -np.inf)
        for c, (t, _) in zip(cands, outcomes):  # failing all: the largest t_social
            better = t > best_t
            out[better], best_t = c[better], np.where(better, t, best_t)
        for rule in (lambda t, s: ~s, lambda t, s: ~s & (t >= limit)):  # later rules win
            chosen = np.zeros(v.shape, bool)
            pick = out.copy()
            for c, (t, s) in zip(cands, outcomes):  # fastest first
                ok = rule(t, s) & ~chosen
                pick[ok], chosen = c[ok], chosen | ok
            out[chosen] = pick[chosen]
        return out
