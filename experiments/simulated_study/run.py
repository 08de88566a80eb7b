"""A full simulated study through the server with the shipped policy (``PLAN.md``): one study of
SPEC §9's protocol on a real ``prefnav serve``, ``prefnav bots`` as its participants, then the
bots' hidden utility of w_best against Table II's w.

    nice -n 10 .venv/bin/python -m experiments.simulated_study.run [--iterations 10] [--steps 500]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from experiments.dry_run.crowd import Server, _get, _post, run_bots, validation_of, wait_for
from experiments.oracle import PairRenderer, SyntheticParticipant
from policies.policy import load_policy
from sim import params as P

HERE = Path(__file__).resolve().parent
NAMES = ["p0", "p1", "p2", "p3", "p4"]
UTILITY, NOISE, STUDY_SEED = "cafe", 0.3, 29
CHECK_SEEDS = (101, 102, 103, 104, 105)  #: env seeds of the utility check, the study's own never


def study_body(steps: int, iterations: int) -> dict:
    return {"name": "simulated study (issue 29)", "participants": NAMES, "layout": "cafe", "agents": 10,
            "steps": steps, "iterations": iterations, "pairs_per_participant": 2, "validation_per_participant": 6,
            "attention_rate": 0.0, "repeat_share": 0.0, "shared_share": 0.0, "allow_equal": False,
            "seed": STUDY_SEED, "controller": "policy"}


def vote(url: str, sid: int, tokens: dict, seed: int) -> int:
    """Every bot answers the pairs it has now."""
    return run_bots(url, sid, [tokens[n] for n in NAMES], ["--utility", UTILITY], NOISE, seed)


def run_study(server: Server, steps: int, iterations: int) -> dict:
    out: dict = {"rounds": []}
    with httpx.Client(base_url=server.url, timeout=60) as http:
        created = _post(http, "/api/studies", study_body(steps, iterations))
        sid = created["id"]
        tokens = {p["name"]: p["token"] for p in created["participants"]}
        wait_for(http, sid, lambda s: s["next_action"] == "start_iteration", "rendered", timeout=1800)
        for k in range(1, iterations + 1):
            t0 = time.monotonic()
            _post(http, f"/api/studies/{sid}/iterations")
            n = vote(server.url, sid, tokens, seed=1000 * k)
            last = k == iterations
            wait_for(http, sid, lambda s: s["next_action"] == ("start_validation" if last else "start_iteration"),
                     "trained", timeout=1800)
            out["rounds"].append({"round": k, "votes": n, "s": round(time.monotonic() - t0, 1)})
            print(f"round {k}/{iterations}: {n} votes, {out['rounds'][-1]['s']} s", flush=True)
        _post(http, f"/api/studies/{sid}/validation")
        wait_for(http, sid, lambda s: s["state"] == "validating" and s["next_action"] == "wait_for_votes",
                 "validation rendered", timeout=1800)
        vote(server.url, sid, tokens, seed=99_000)
        st = _get(http, f"/api/studies/{sid}")
        if st["state"] != "done":
            raise RuntimeError(f"study {sid} is {st['state']!r} after the validation votes, not done")
        summary = _get(http, f"/api/studies/{sid}/summary")
        r = http.get(f"/api/studies/{sid}/export", params={"format": "json"}, headers={"Authorization": server.auth})
        r.raise_for_status()
        export = r.json()
    out.update({"study_id": sid, "w_best": summary["w_best"], "validation": validation_of(export, NAMES),
                "server_validation": summary["validation"], "model_agreement": summary["model_agreement"]})
    return out


def utility_check(w_best, steps: int) -> dict:
    """The bots' noiseless hidden utility and mean speed of w_best and Table II's w, rendered with
    the shipped policy in the study setting, mean over :data:`CHECK_SEEDS`."""
    names = ["w_best", *P.BASELINES]
    W = np.stack([np.asarray(w_best, dtype=np.float64), *P.BASELINES.values()])
    renderer = PairRenderer("cafe", load_policy(None), n_agents=10, steps=steps)
    judge = SyntheticParticipant.named(UTILITY, temperature=0.0)
    util, speed = np.zeros(len(W)), np.zeros(len(W))
    for seed in CHECK_SEEDS:
        for k, traj in enumerate(renderer.render(W, seed)):
            util[k] += judge.utility_of(traj) / len(CHECK_SEEDS)
            speed[k] += float(np.abs(traj.v).mean()) / len(CHECK_SEEDS)
    rows = [{"w": n, "utility": float(u), "mean_speed": float(v)} for n, u, v in zip(names, util, speed)]
    ranked = sorted(rows, key=lambda r: -r["utility"])
    return {"rows": rows, "w_best_rank": 1 + [r["w"] for r in ranked].index("w_best"),
            "best_baseline": next(r for r in ranked if r["w"] != "w_best")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    args = ap.parse_args(argv)
    for name in ("steps", "iterations"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="prefnav-simulated-study-") as tmp:
        server = Server(Path(tmp), controller="policy")
        try:
            print(f"server {server.url} on {tmp} (the shipped policy, no viewer)", flush=True)
            study = run_study(server, args.steps, args.iterations)
        finally:
            server.stop()
    check = utility_check(study["w_best"], args.steps)
    v = study["validation"]
    best = next(r for r in check["rows"] if r["w"] == "w_best")
    works = v["k"] >= 27 and best["utility"] >= check["best_baseline"]["utility"]
    result = {"command": f"nice -n {os.nice(0)} .venv/bin/python -m experiments.simulated_study.run "
                         + " ".join(argv if argv is not None else sys.argv[1:]),
              "settings": study_body(args.steps, args.iterations), "utility": UTILITY, "noise": NOISE,
              "study": study, "utility_check": check, "works_end_to_end": works,
              "run_s": round(time.monotonic() - t0, 1)}
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"validation {v['k']}/{v['n']}; w_best {P.describe(np.asarray(study['w_best']))}; its utility rank "
          f"{check['w_best_rank']} of {len(check['rows'])} (best baseline {check['best_baseline']['w']}); "
          f"{'works' if works else 'does not work'} end to end by PLAN.md; {result['run_s']:.0f} s; written to {args.out}",
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
