"""Emergency stops per agent per episode of a policy on training-like layouts, by cause.

A diagnostic for the policy issue: do lineages trained on the current simulator learn worse
because its emergency stop fires more often for the same behaviour? It steps 8 environments of
10 agents for one training episode (1000 steps, stochastic actions as in training, each agent
its own uniform w) on 8 procedural mazes and 8 rooms, and prints one JSON line per policy:
stops (not counting collisions), collisions, waypoints, return, steps with r_social, and, on the
current simulator, the stops split by the first rule that fired (agent TTC, agents' scan
points, the obstacle sweep, a held turn).

``--sim-root DIR`` runs another simulator (its ``sim/`` package in DIR), e.g. the one the
shipped policy was trained on::

    mkdir -p /tmp/oldsim && git archive f0249a7 sim | tar -x -C /tmp/oldsim
    python scripts/stop_census.py --sim-root /tmp/oldsim --policy policies/checkpoints/adaptable.pt
"""
import argparse
import json
import sys
from pathlib import Path

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--policy", action="append", required=True, help="checkpoint (repeat for several)")
ap.add_argument("--sim-root", help="a directory holding another simulator's sim/ package")
ap.add_argument("--steps", type=int, default=1000)
ap.add_argument("--layouts", type=int, default=8, help="mazes, and as many rooms")
ap.add_argument("--seed", type=int, default=7)
ap.add_argument("--deterministic", action="store_true")
args = ap.parse_args()
if args.sim_root:
    if not (Path(args.sim_root) / "sim" / "env.py").is_file():
        ap.error(f"--sim-root {args.sim_root}: no sim/env.py there")
    sys.path.insert(0, str(Path(args.sim_root).resolve()))
sys.path.insert(1, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from policies.policy import load_policy  # noqa: E402
from sim import params as P  # noqa: E402
from sim.bank import World  # noqa: E402
from sim.env import NavEnv  # noqa: E402
from sim.layout import make_layout  # noqa: E402
from sim.world import compile_layout  # noqa: E402

torch.set_num_threads(1)
names = [("maze", i) for i in range(args.layouts)] + [("room", i) for i in range(args.layouts)]
world = World.from_compiled([compile_layout(make_layout(n, s)) for n, s in names])

# The current simulator's stop rules, recorded as step() computes them.
RULES = ["_ttc_agents", "_ttc_agent_points", "_sweep_touches_static"]
seen: dict = {}
by_cause = all(hasattr(NavEnv, r) for r in RULES)
if by_cause:
    from sim.env import STOP_TTC

    for name in RULES:
        def recorded(self, *a, _orig=getattr(NavEnv, name), _name=name, **k):
            seen[_name] = out = _orig(self, *a, **k)
            return out
        setattr(NavEnv, name, recorded)

for path in args.policy:
    torch.manual_seed(0)
    policy = load_policy(path)
    env = NavEnv(world, n_envs=8, n_agents=10, max_steps=args.steps, seed=args.seed,
                 layout_sampler=lambda rng: int(rng.integers(len(world))),
                 params_sampler=lambda rng, n: P.sample(rng, n))
    obs, hidden = env.reset(), None
    keys = ["stops", "collisions", "waypoints", "return", "social_steps"]
    if by_cause:
        keys += ["stops_agent_ttc", "stops_agent_points", "stops_obstacle_sweep", "stops_turn_held"]
    total = dict.fromkeys(keys, 0.0)
    for _ in range(args.steps):
        action, hidden = policy.act(obs, env.w, hidden, deterministic=args.deterministic)
        res = env.step(action)
        stop = res.stop & ~res.collision
        total["stops"] += stop.sum()
        total["collisions"] += res.collision.sum()
        total["waypoints"] += res.parts["waypoint"].sum()
        total["return"] += res.reward.sum()
        total["social_steps"] += (res.parts["social"] != 0).sum()
        if by_cause:
            a = seen["_ttc_agents"] < STOP_TTC
            b = (seen["_ttc_agent_points"] < STOP_TTC) & ~a
            c = seen["_sweep_touches_static"] & ~a & ~b
            total["stops_agent_ttc"] += (a & stop).sum()
            total["stops_agent_points"] += (b & stop).sum()
            total["stops_obstacle_sweep"] += (c & stop).sum()
            total["stops_turn_held"] += (stop & ~(a | b | c)).sum()
        obs = res.obs
        if res.truncated.any():
            break
    n = env.E * env.N
    print(json.dumps({"policy": path, "simulator": args.sim_root or "current", "steps": args.steps,
                      "deterministic": args.deterministic,
                      **{k: round(float(v) / n, 2) for k, v in total.items()}}), flush=True)
