"""Attention checks (issue 31, item 1): a pair where one side is clearly worse to anyone watching.

The choice: **the same run, frozen**. Both sides are rendered from one w and one env seed, so
they start identically; on the worse side every robot stops dead a third of the way in
(:data:`FREEZE_AT`) and stays where it is, marked stopped, for the rest of the clip. Why this and
not, say, a controller that collides:

- it is unmistakable to a person who watches (nothing moves for two thirds of the clip) and to
  the overlays (speed 0, every robot stopped), whatever the w, the layout and the controller, so
  its answer does not depend on taste: a careful participant of any preference picks the clean
  run; a colliding controller would be worse only to those who mind collisions, and a w that
  already collides a lot would make the two sides hard to tell apart;
- it is made from a rendered run, so it has the payload shape, the length, the frame rate and the
  rendering time of any other pair: nothing but watching it tells it apart;
- it needs nothing new in the simulator (``sim/`` is not touched).

Stored as a query with ``role="attention"``, ``w1 == w2`` (the clean run is ``traj1``, the frozen
one ``traj2``); which side shows which is drawn like any other pair's. Passed: the vote chose the
clean run (an "about equal" fails). Never in D_preference, never in the agreement statistics.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from sim.trajectory import Trajectory

#: Fraction of the clip after which the frozen side stops moving.
FREEZE_AT = 1 / 3
ROLE = "attention"


def freeze_step(steps: int) -> int:
    """The step from which the frozen side does not move (at least 1, before the last)."""
    return max(1, min(steps - 1, int(round(steps * FREEZE_AT))))


def frozen(traj: Trajectory, at: int | None = None) -> Trajectory:
    """``traj`` with every robot frozen from step ``at`` on: poses and current waypoints held at
    step ``at``, speeds 0, every robot marked stopped, reward parts 0, t_social held."""
    at = freeze_step(traj.steps) if at is None else int(at)
    poses, wps = traj.poses.copy(), traj.waypoints.copy()
    poses[at:] = poses[at]
    wps[at:] = wps[at]
    v, om, parts = traj.v.copy(), traj.omega.copy(), traj.parts.copy()
    v[at:], om[at:], parts[at:] = 0.0, 0.0, 0.0
    stop = traj.stop.copy()
    stop[at:] = True
    t_social = traj.t_social.copy()
    t_social[at:] = t_social[at - 1]
    return dataclasses.replace(traj, poses=poses, waypoints=wps, v=v, omega=om, parts=parts,
                               stop=stop.astype(bool), collision=traj.collision.copy(), t_social=t_social)


def passed(q) -> bool | None:
    """Whether an answered check chose the clean run (``traj1``); None unanswered."""
    if q.vote is None:
        return None
    if q.vote.choice not in ("A", "B"):
        return False
    return (q.vote.choice == "A") == q.first_is_a


def figures(queries, fail_share: float) -> dict:
    """One participant's checks: ``passed`` of ``of`` answered, ``failed``, and ``flagged``
    (more than ``fail_share`` of the answered checks failed)."""
    res = [passed(q) for q in queries if q.role == ROLE]
    done = [r for r in res if r is not None]
    ok = sum(done)
    failed = len(done) - ok
    return {"passed": ok, "of": len(done), "failed": failed,
            "flagged": bool(done) and failed / len(done) > float(fail_share)}


def checks_due(rate: float, ordinary: int, checks: int) -> int:
    """How many more checks bring a participant's to ``rate`` of their pairs: with ``ordinary``
    other pairs (this round's included) and ``checks`` so far, round(rate / (1 - rate) x ordinary)
    minus those. Counted over the whole study, so small rounds still get their share."""
    if rate <= 0:
        return 0
    return max(0, int(np.floor(rate / (1.0 - rate) * ordinary + 0.5)) - checks)
