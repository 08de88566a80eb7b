"""Experience collection for Algorithm 1, in rounds, inline or in a second process.

A round: the learner hands over its actor's weights, the collector steps every training
environment ``steps`` times with them and returns the transitions. The learner meanwhile spends
the updates the previous round earned, then adds this round's data to its replay. So the acting
policy is at most one round (``collect_steps * updates_per_step`` updates) behind the learner.

The order of work is the same whether the collector runs in this process (``InlineCollector``)
or in another (``ProcessCollector``, which lets the environments step on the second core while
the first one updates): each side draws only from its own random streams, so both give the same
run bit for bit (tests/policies/test_train.py).
"""
from __future__ import annotations

import multiprocessing
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from policies.config import TrainConfig
from policies.networks import OBS_DIM, Actor
from sim import params as P
from sim.env import NavEnv


@dataclass
class Round:
    """What one round collected: ``steps`` time steps for every agent stream (S = E * N)."""

    obs: np.ndarray  #: (K, S, 26)
    w: np.ndarray  #: (K, S, 7) normalised
    act: np.ndarray  #: (K, S, 2)
    rew: np.ndarray  #: (K, S)
    #: one entry per time step at which environments ended their episode: the step's index in the
    #: round, how many environments ended, and their mean return, waypoints, stops and collisions per agent
    episode_ends: list[dict] = field(default_factory=list)


class CollectorError(RuntimeError):
    """The collector process failed; the message carries its traceback."""


class InlineCollector:
    """The training environments and the acting actor, stepped in this process."""

    def __init__(self, cfg: TrainConfig, world, run_seed: int, warmup_steps: int):
        self.cfg = cfg
        if cfg.fixed_params:
            w_fixed = P.parse(cfg.fixed_params)
            sampler = lambda rng, n: np.broadcast_to(w_fixed, (n, P.DIM)).copy()  # noqa: E731
        else:
            sampler = lambda rng, n: P.sample(rng, n)  # noqa: E731
        self.env = NavEnv(world, n_envs=cfg.n_envs, n_agents=cfg.n_agents, max_steps=cfg.episode_steps,
                          seed=run_seed, layout_sampler=lambda rng: int(rng.integers(len(world))),
                          params_sampler=sampler)
        # Own streams (not the learner's, not torch's global one): the collector's draws must not
        # depend on where it runs.
        self.rng = np.random.default_rng([run_seed, 1])
        self.noise = torch.Generator().manual_seed(run_seed)
        with torch.random.fork_rng(devices=[]):  # its weights come from the learner: leave torch's stream as it was
            self.actor = Actor(cfg.net)
        self.obs = self.env.reset()
        self.S = cfg.n_envs * cfg.n_agents
        self.hidden = torch.zeros(1, self.S, cfg.net.gru_hidden)
        self.random_steps_left = warmup_steps
        self.stats = np.zeros((4, cfg.n_envs, cfg.n_agents))  # return, waypoints, stops, collisions

    def start(self, weights: dict, steps: int) -> None:
        self._pending = self.collect(weights, steps)

    def finish(self) -> Round:
        return self._pending

    def close(self) -> None:
        pass

    @torch.no_grad()
    def collect(self, weights: dict, steps: int) -> Round:
        cfg, S = self.cfg, self.S
        self.actor.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
        out = Round(np.empty((steps, S, OBS_DIM), np.float32), np.empty((steps, S, P.DIM), np.float32),
                    np.empty((steps, S, 2), np.float32), np.empty((steps, S), np.float32))
        for k in range(steps):
            w_norm = P.normalize(self.env.w).reshape(S, P.DIM).astype(np.float32)
            if self.random_steps_left > 0:
                action = self.rng.uniform(-1, 1, (S, 2))
                self.random_steps_left -= 1
            else:
                mu, log_std, self.hidden = self.actor(torch.from_numpy(self.obs.reshape(S, 1, OBS_DIM)),
                                                      torch.from_numpy(w_norm[:, None]), self.hidden)
                action = Actor.sample(mu, log_std, generator=self.noise)[0][:, 0].numpy()
            res = self.env.step(action.reshape(cfg.n_envs, cfg.n_agents, 2))
            out.obs[k], out.w[k], out.act[k], out.rew[k] = self.obs.reshape(S, OBS_DIM), w_norm, action, res.reward.reshape(S)
            self.stats += (res.reward, res.parts["waypoint"], res.stop & ~res.collision, res.collision)
            if res.truncated.any():
                tr = res.truncated
                self.hidden[:, torch.from_numpy(np.repeat(tr, cfg.n_agents))] = 0.0
                ret, wp, stops, coll = (float(a[tr].mean()) for a in self.stats)
                out.episode_ends.append({"step": k, "episodes": int(tr.sum()),
                                         "episode_return": ret, "waypoints": wp, "stops": stops, "collisions": coll})
                self.stats[:, tr] = 0.0
            self.obs = res.obs
        return out


def _serve(conn, cfg_dict: dict, pool_cache: str, run_seed: int, warmup_steps: int, torch_threads: int,
           progress: bool) -> None:
    """The collector process: build (or read) the layout pool, then answer rounds until told to stop."""
    try:
        from policies.train import training_world  # the pool builder lives with the trainer

        cfg = TrainConfig.from_dict(cfg_dict)
        torch.set_num_threads(torch_threads)  # the learner's: the same kernels, the same rounding
        world = training_world(cfg, cache=Path(pool_cache), progress=progress)
        collector = InlineCollector(cfg, world, run_seed, warmup_steps)
        conn.send(("ready", None))
        while True:
            try:
                msg = conn.recv()
            except EOFError:
                return  # the learner is gone: nothing to report to
            if msg is None:
                return
            conn.send(("round", collector.collect(*msg)))
    except KeyboardInterrupt:
        pass  # Ctrl-C reaches the whole process group; the learner handles it
    except BaseException:  # noqa: BLE001 - anything else goes back to the learner, with its traceback
        try:
            conn.send(("error", traceback.format_exc()))
        except (BrokenPipeError, OSError):
            pass


class ProcessCollector:
    """:class:`InlineCollector` in a child process, so that collecting overlaps the updates."""

    def __init__(self, cfg: TrainConfig, pool_cache: Path, run_seed: int, warmup_steps: int, progress: bool):
        ctx = multiprocessing.get_context("spawn")  # never fork a process that has torch threads
        self.conn, child = ctx.Pipe()
        # Not a daemon: the child may compile the layout pool with worker processes of its own.
        self.proc = ctx.Process(target=_serve, name="prefnav-collector", daemon=False,
                                args=(child, cfg.to_dict(), str(pool_cache), run_seed, warmup_steps,
                                      torch.get_num_threads(), progress))
        self.proc.start()
        child.close()
        self.in_flight = False
        try:
            self._receive("ready")
        except BaseException:
            self.close()
            raise

    def _died(self) -> CollectorError:
        self.proc.join(timeout=5)
        return CollectorError(f"the collector process exited (code {self.proc.exitcode}) without a reply")

    def _receive(self, expected: str):
        try:
            kind, payload = self.conn.recv()
        except (EOFError, OSError):
            raise self._died() from None
        if kind == "error":
            raise CollectorError("the collector process failed:\n" + payload)
        if kind != expected:
            raise CollectorError(f"the collector process answered {kind!r} where {expected!r} was due")
        return payload

    def start(self, weights: dict, steps: int) -> None:
        try:
            self.conn.send((weights, steps))
        except (BrokenPipeError, OSError):
            raise self._died() from None
        self.in_flight = True

    def finish(self) -> Round:
        self.in_flight = False
        return self._receive("round")

    def close(self) -> None:
        if self.in_flight:
            # A round nobody will read: closing our end makes the child's send fail, so it exits
            # now instead of blocking on a full pipe.
            self.conn.close()
        else:
            try:
                self.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        self.proc.join(timeout=30)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=5)
        self.conn.close()
