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
from policies.w_sampling import sample_training_w
from sim import params as P
from sim import privileged
from sim.env import NavEnv


@dataclass
class Round:
    """What one round collected: ``steps`` time steps for every agent stream (S = E * N)."""

    obs: np.ndarray  #: (K, S, 26)
    w: np.ndarray  #: (K, S, 7) normalised
    act: np.ndarray  #: (K, S, 2)
    rew: np.ndarray  #: (K, S)
    free: np.ndarray  #: (K, S) the w-free part of the reward: base + 0.1 waypointDist + waypoint
    stop: np.ndarray  #: (K, S) bool: emergency stop or collision
    t_social: np.ndarray  #: (K, S)
    priv: np.ndarray | None  #: (K, S, sim.privileged.DIM), if the critic is privileged
    #: one entry per time step at which environments ended their episode: the step's index in the
    #: round, how many environments ended, and their mean return, waypoints, stops and collisions per agent
    episode_ends: list[dict] = field(default_factory=list)


class CollectorError(RuntimeError):
    """The collector process failed; the message carries its traceback."""


def crowd_sizes(cfg: TrainConfig) -> list[int]:
    """Agents in each of the ``small_crowds`` extra environments: 1 up to 0.7 ``n_agents``."""
    if not cfg.small_crowds:
        return []
    top = max(1, round(0.7 * cfg.n_agents))
    return [int(round(x)) for x in np.linspace(1, top, cfg.small_crowds)]


def n_streams(cfg: TrainConfig) -> int:
    """Agent streams of a training run (S): the main environments' agents and the small crowds'."""
    return cfg.n_envs * cfg.n_agents + sum(crowd_sizes(cfg))


class InlineCollector:
    """The training environments and the acting actor, stepped in this process.

    ``n_envs`` environments of ``n_agents`` and, if ``small_crowds``, single environments with
    fewer agents (:func:`crowd_sizes`); they all start and truncate together, so the replay's
    episode clock holds for every stream. Streams are the main agents first, then each crowd's.
    """

    def __init__(self, cfg: TrainConfig, world, run_seed: int, warmup_steps: int):
        self.cfg = cfg
        if cfg.fixed_params:
            w_fixed = P.parse(cfg.fixed_params)
            sampler = lambda rng, n: np.broadcast_to(w_fixed, (n, P.DIM)).copy()  # noqa: E731
        else:
            sampler = lambda rng, n: sample_training_w(rng, n, cfg.corner_share, cfg.corner_jitter)  # noqa: E731
        shapes = [(cfg.n_envs, cfg.n_agents)] + [(1, n) for n in crowd_sizes(cfg)]
        self.envs = [NavEnv(world, n_envs=e, n_agents=n, max_steps=cfg.episode_steps, seed=run_seed if k == 0 else run_seed * 1009 + k,
                            layout_sampler=lambda rng: int(rng.integers(len(world))), params_sampler=sampler)
                     for k, (e, n) in enumerate(shapes)]
        self.sizes = [e * n for e, n in shapes]
        # Own streams (not the learner's, not torch's global one): the collector's draws must not
        # depend on where it runs.
        self.rng = np.random.default_rng([run_seed, 1])
        self.noise = torch.Generator().manual_seed(run_seed)
        with torch.random.fork_rng(devices=[]):  # its weights come from the learner: leave torch's stream as it was
            self.actor = Actor(cfg.net)
        self.obs = [env.reset() for env in self.envs]
        self.S = sum(self.sizes)
        self.hidden = torch.zeros(1, self.S, cfg.net.gru_hidden)
        self.random_steps_left = warmup_steps
        self.stats = np.zeros((4, self.S))  # return, waypoints, stops, collisions

    def start(self, weights: dict, steps: int) -> None:
        self._pending = self.collect(weights, steps)

    def finish(self) -> Round:
        return self._pending

    def close(self) -> None:
        pass

    def _flat(self, arrays) -> np.ndarray:
        return np.concatenate([a.reshape(n, *a.shape[2:]) for a, n in zip(arrays, self.sizes)])

    @torch.no_grad()
    def collect(self, weights: dict, steps: int) -> Round:
        cfg, S = self.cfg, self.S
        self.actor.load_state_dict({k: torch.from_numpy(v) for k, v in weights.items()})
        f32 = lambda *shape: np.empty((steps, S) + shape, np.float32)  # noqa: E731
        out = Round(f32(OBS_DIM), f32(P.DIM), f32(2), f32(), f32(), np.empty((steps, S), bool), f32(),
                    f32(privileged.DIM) if cfg.privileged_critic else None)
        cuts = np.cumsum(self.sizes)[:-1]
        for k in range(steps):
            w_norm = P.normalize(self._flat([env.w for env in self.envs])).astype(np.float32)
            obs = self._flat(self.obs)
            if out.priv is not None:
                out.priv[k] = self._flat([privileged.privileged_state(env) for env in self.envs])
            if self.random_steps_left > 0:
                action = self.rng.uniform(-1, 1, (S, 2))
                self.random_steps_left -= 1
            else:
                mu, log_std, self.hidden = self.actor(torch.from_numpy(obs[:, None]), torch.from_numpy(w_norm[:, None]),
                                                      self.hidden)
                action = Actor.sample(mu, log_std, generator=self.noise)[0][:, 0].numpy()
            results = [env.step(a.reshape(env.E, env.N, 2)) for env, a in zip(self.envs, np.split(action, cuts))]
            rew = self._flat([r.reward for r in results])
            parts = {key: self._flat([r.parts[key] for r in results]) for key in ("base", "waypointDist", "waypoint")}
            stop = self._flat([r.stop | r.collision for r in results])
            collision = self._flat([r.collision for r in results])
            out.obs[k], out.w[k], out.act[k], out.rew[k] = obs, w_norm, action, rew
            out.free[k] = parts["base"] + 0.1 * parts["waypointDist"] + parts["waypoint"]
            out.stop[k] = stop
            out.t_social[k] = self._flat([r.t_social for r in results])
            self.stats += (rew, parts["waypoint"], stop & ~collision, collision)
            tr = self._flat([np.repeat(r.truncated, env.N) for r, env in zip(results, self.envs)])
            if tr.any():
                self.hidden[:, torch.from_numpy(tr)] = 0.0
                ret, wp, stops, coll = (float(a[tr].mean()) for a in self.stats)
                n_ended = sum(int(r.truncated.sum()) for r in results)
                out.episode_ends.append({"step": k, "episodes": n_ended,
                                         "episode_return": ret, "waypoints": wp, "stops": stops, "collisions": coll})
                self.stats[:, tr] = 0.0
            self.obs = [r.obs for r in results]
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
