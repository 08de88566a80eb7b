"""Mean speed of one agent alone in empty square boxes, with w's social terms off and at max.

A diagnostic for the policy issue's maxV shortfall: `prefnav evaluate`'s alone rows show the
policy slowing down under strong social terms with nobody near. Other agents are seen by the
scan like walls (SPEC §3), so a slow-down that only happens when walls are within the scan's
3 m reach is caution about what the scan cannot tell apart; one that also happens in open space
is a prior on w alone. Each box is a walled square with nothing inside; the rows are
`policies.evaluate.alone_params()` (motion numbers at Table II's mid). One JSON line per box
side and row::

    python scripts/alone_in_box.py --policy policies/checkpoints/adaptable.pt
"""
import argparse
import json
import sys
from pathlib import Path

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--policy", required=True, help="checkpoint")
ap.add_argument("--sides", default="6,10,14,20,30", help="box sides in metres, comma-separated")
ap.add_argument("--steps", type=int, default=500)
args = ap.parse_args()
try:
    sides = [float(s) for s in args.sides.split(",")]
except ValueError:
    ap.error(f"--sides {args.sides!r}: expected comma-separated numbers")
if any(not 4.0 <= s <= 40.0 for s in sides):
    ap.error(f"--sides {args.sides!r}: each side must be within [4, 40] m")
if args.steps < 1:
    ap.error(f"--steps {args.steps}: must be at least 1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policies.evaluate import EVAL_SEED, alone_params  # noqa: E402
from policies.policy import load_policy  # noqa: E402
from sim.bank import World  # noqa: E402
from sim.layout import Layout, _segs, box_walls  # noqa: E402
from sim.rollout import rollout  # noqa: E402
from sim.trajectory import summary  # noqa: E402

policy = load_policy(args.policy)
labels, W = alone_params()
for side in sides:
    # not a named layout: make_layout("box", ...) fails rather than rebuilding some other room
    world = World.build(Layout("box", 0, (0.0, 0.0, side, side), _segs(box_walls(0, 0, side, side))))
    trajs = rollout(world, policy, W, n_agents=1, steps=args.steps, seed=EVAL_SEED)
    for label, traj in zip(labels, trajs):
        s = summary(traj)
        print(json.dumps({"side_m": side, **label, "mean_speed": round(s["mean_speed"], 3),
                          "waypoints": s["waypoints_per_agent"], "stops": s["stops_per_agent"]}), flush=True)
