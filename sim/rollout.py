"""Run a controller in the batched environment and record :class:`Trajectory` objects."""
from __future__ import annotations

import numpy as np

from sim import params as P
from sim.bank import World
from sim.env import REWARD_PARTS, NavEnv
from sim.trajectory import Trajectory


def rollout(world: World, controller, w: np.ndarray, *, n_agents: int = 10, steps: int = 500,
            seed: int = 0, progress=None) -> list[Trajectory]:
    """Roll out one environment per row of ``w`` on ``world``'s first layout, one seed for all.

    Args:
        w: ``(7,)`` or ``(B, 7)``: each of the B environments runs all its agents at one w;
            they share the env seed, so starts, waypoints and noise are the same in every one
            (the pair of a preference query is ``rollout(world, c, [w1, w2], seed=s)``).
            ``(B, N, 7)`` gives each agent its own w.
        controller: anything with ``act(obs, w, hidden) -> (action, hidden)`` and
            ``initial_hidden(batch_shape)``.
    Returns:
        B trajectories.
    """
    w = P.validate(w)
    if w.ndim == 1:
        w = w[None]
    if w.ndim == 2:
        w = np.repeat(w[:, None, :], n_agents, axis=1)
    B = w.shape[0]
    # One environment per row, all seeded alike: each runs its own NavEnv so that random
    # streams coincide exactly (a batched env would give env b its own spawn stream).
    envs = [NavEnv(world, n_envs=1, n_agents=n_agents, max_steps=steps + 1, seed=seed) for _ in range(B)]
    obs = np.concatenate([env.reset(w[b:b + 1]) for b, env in enumerate(envs)])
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
        for b, env in enumerate(envs):
            poses[t, b, :, :2] = env.pos[0]
            poses[t, b, :, 2] = env.theta[0]
            wps[t, b] = env.waypoints_xy()[0]

    snapshot(0)
    for t in range(steps):
        action, hidden = controller.act(obs, w, hidden)
        outs = [env.step(action[b:b + 1]) for b, env in enumerate(envs)]
        obs = np.concatenate([o.obs for o in outs])
        for b, o in enumerate(outs):
            v[t, b], om[t, b] = envs[b].v[0], envs[b].om[0]
            parts[t, b] = np.stack([o.parts[k][0] for k in REWARD_PARTS], axis=-1)
            stop[t, b], coll[t, b], t_soc[t, b] = o.stop[0], o.collision[0], o.t_social[0]
        snapshot(t + 1)
        if progress is not None:
            progress(t + 1)
    comp = world.layouts[0].layout
    name = getattr(controller, "name", type(controller).__name__)
    return [
        Trajectory(comp.name, comp.seed, int(seed), w[b], poses[:, b], v[:, b], om[:, b], parts[:, b],
                   stop[:, b], coll[:, b], t_soc[:, b], wps[:, b], controller=name)
        for b in range(B)
    ]
