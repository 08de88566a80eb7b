"""Rendering trajectories for queries: the shipped policy (or the scripted controller) in the study layout."""
from __future__ import annotations

import logging
import threading
from functools import lru_cache

import numpy as np

from sim.bank import World
from sim.rollout import rollout
from sim.trajectory import Trajectory, overlay_series

log = logging.getLogger("prefnav.render")

LAYOUT_SEED = 0  #: the study's cafe is always ``cafe`` seed 0; queries vary the env seed


@lru_cache(maxsize=8)
def world_for(layout: str) -> World:
    return World.named(layout, LAYOUT_SEED)


class Renderer:
    """Loads the controller once; renders both sides of a pair from one env seed."""

    def __init__(self, controller: str = "policy", policy_path=None):
        self.kind = controller
        self.policy_path = policy_path
        self._controller = None
        self._lock = threading.Lock()

    @property
    def controller(self):
        with self._lock:
            if self._controller is None:
                if self.kind == "scripted":
                    from sim.scripted import ScriptedController

                    self._controller = ScriptedController()
                else:
                    from policies import DEFAULT_CHECKPOINT, load_policy

                    path = self.policy_path or DEFAULT_CHECKPOINT
                    if self.policy_path is None and not path.is_file():
                        # A checkout without the trained policy still runs studies.
                        from sim.scripted import ScriptedController

                        log.warning("no policy checkpoint at %s: rendering with the scripted controller", path)
                        self.kind = "scripted"
                        self._controller = ScriptedController()
                    else:
                        self._controller = load_policy(path)
            return self._controller

    def render_pair(self, layout: str, w1, w2, n_agents: int, steps: int, env_seed: int) -> tuple[Trajectory, Trajectory]:
        W = np.stack([np.asarray(w1, float), np.asarray(w2, float)])
        t1, t2 = rollout(world_for(layout), self.controller, W, n_agents=n_agents, steps=steps, seed=env_seed)
        return t1, t2


def participant_view(traj: Trajectory) -> dict:
    """What a participant's browser gets for one side: motion and overlay numbers, never w."""
    ov = overlay_series(traj)
    r3 = lambda a: np.round(np.asarray(a, dtype=float), 3).tolist()  # noqa: E731
    return {
        "layout": traj.layout,
        "steps": traj.steps,
        "n_agents": traj.n_agents,
        "dt": traj.dt,
        "poses": r3(traj.poses),
        "stop": (traj.stop | traj.collision).astype(int).tolist(),
        "overlay": {k: r3(v) for k, v in ov.items()},
    }
