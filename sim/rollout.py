"""Run a controller in the batched environment and record :class:`Trajectory` objects."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from sim import params as P
from sim.bank import World
from sim.env import REWARD_PARTS, NavEnv, seed_list
from sim.trajectory import Trajectory


def rollout(world: World, controller, w: np.ndarray, *, n_agents: int = 10, steps: int = 500,
            seed: int | Sequence[int] = 0, progress=None) -> list[Trajectory]:
    """Roll out one environment per row of ``w`` on ``world``'s first layout, one seed for all.

    Args:
        w: ``(7,)`` or ``(B, 7)``: each of the B environments runs all its agents at one w;
            they share the env seed (``shared_episodes``), so starts, waypoints and noise are
            the same in every one (a query's pair is ``rollout(world, c, [w1, w2], seed=s)``).
            ``(B, N, 7)`` gives each agent its own w.
        seed: one seed, or G seeds for G consecutive groups of B / G rows, each group sharing
            its own starts, waypoints and noise (G query pairs in one batch:
            ``rollout(world, c, [w1, w2, w3, w4], seed=[s, t])``). A group's trajectories are
            those of a rollout of that group alone, bit for bit, with any controller whose
            arithmetic does not depend on the batch (the scripted controller; the shipped
            policy pads small batches to that end).
        controller: anything with ``act(obs, w, hidden) -> (action, hidden)`` and
            ``initial_hidden(batch_shape)``.
        progress: called with the number of steps done after each step.
    Returns:
        B trajectories.
    """
    w = P.validate(w)
    if w.ndim == 1:
        w = w[None]
    if w.ndim == 2:
        w = np.repeat(w[:, None, :], n_agents, axis=1)
    B = w.shape[0]
    seeds = seed_list(seed)
    env = NavEnv(world, n_envs=B, n_agents=n_agents, max_steps=steps + 1, seed=seeds, shared_episodes=True)
    obs = env.reset(w)
    hidden = controller.initial_hidden((B, n_agents))
    poses = np.zeros((steps + 1, B, n_agents, 3))
    wps = np.zeros((steps + 1, B, n_agents, 2))
    v = np.zeros((steps, B, n_agents))
    om = np.zeros_like(v)
    parts = np.zeros((steps, B, n_agents, len(REWARD_PARTS)))
    stop = np.zeros((steps, B, n_agents), bool)
    coll = np.zeros_like(stop)
    t_soc = np.zeros_like(v)

    def snapshot(t):
        poses[t, ..., :2] = env.pos
        poses[t, ..., 2] = env.theta
        wps[t] = env.waypoints_xy()

    snapshot(0)
    for t in range(steps):
        action, hidden = controller.act(obs, w, hidden)
        out = env.step(action)
        obs = out.obs
        v[t], om[t] = env.v, env.om
        parts[t] = np.stack([out.parts[k] for k in REWARD_PARTS], axis=-1)
        stop[t], coll[t], t_soc[t] = out.stop, out.collision, out.t_social
        snapshot(t + 1)
        if progress is not None:
            progress(t + 1)
    comp = world.layouts[0].layout
    name = getattr(controller, "name", type(controller).__name__)
    return [
        Trajectory(comp.name, comp.seed, seeds[b * len(seeds) // B], w[b], poses[:, b], v[:, b], om[:, b], parts[:, b],
                   stop[:, b], coll[:, b], t_soc[:, b], wps[:, b], controller=name)
        for b in range(B)
    ]
