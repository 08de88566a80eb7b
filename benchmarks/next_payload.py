"""What storing each pair's participant payload at render (migration 0008) saves per request:
``GET /api/me/next`` for the study's default pair (10 robots, 500 steps per side) sent from the
stored sides, against the same answer built from the trajectories' files, as every pair was
before and a pair rendered before the migration still is.

In process (the real app, Starlette's TestClient, a fresh SQLite file): two participants'
pairs, one with its stored payload and one with it removed, asked for in turn with gzip (as a
browser asks), and the stored one also without (``identity``: what the gzip middleware adds),
so that whatever else the machine runs weighs on all alike. Medians of ``--repeats`` requests
each, whole (``ms_*``) and the app's share (``app_ms_*``, its Server-Timing). That the two ways
answer the same bytes is tests/server/test_stored_payload.py's.

Prints one JSON object and appends it to benchmarks/results/next_payload.jsonl::

    python benchmarks/next_payload.py [--repeats 30] [--controller scripted]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--controller", default="scripted", choices=["scripted", "policy"])
    args = ap.parse_args()

    from server.models import Trajectory as TrajRow
    from server.render import Renderer
    from server.worker import Worker
    from tests.server.conftest import ADMIN, bearer
    from tests.server.inproc import app_client

    with tempfile.TemporaryDirectory() as tmp, app_client(Path(tmp)) as client:
        study = {"name": "stored", "participants": ["ann", "bob"], "agents": 10, "steps": 500, "iterations": 1,
                 "pairs_per_participant": 1, "controller": args.controller}
        created = client.post("/api/studies", json=study, headers=bearer(ADMIN)).json()
        assert Worker(client.app.state.db, Renderer(args.controller)).run_one()
        client.post(f"/api/studies/{created['id']}/iterations", headers=bearer(ADMIN)).raise_for_status()
        stored, built = (bearer(p["token"]) for p in created["participants"])
        first = client.get("/api/me/next", headers=built).json()  # bob's pair: payload removed
        with client.app.state.db.session() as s:
            for side in "AB":
                s.get(TrajRow, first[side]["trajectory_id"]).payload = None
        asks = {"stored": (stored, "gzip"), "built": (built, "gzip"), "stored_identity": (stored, "identity")}
        times = {name: [] for name in asks}
        app = {name: [] for name in asks}
        for _ in range(args.repeats):
            for name, (who, encoding) in asks.items():
                t0 = time.perf_counter()
                r = client.get("/api/me/next", headers={**who, "Accept-Encoding": encoding})
                times[name].append((time.perf_counter() - t0) * 1e3)
                assert r.status_code == 200 and r.json()["status"] == "pair"
                app[name].append(float(r.headers["server-timing"].split("dur=")[1]))  # server.timing
    out = {"benchmark": "next_payload", "controller": args.controller, "agents": 10, "steps": 500,
           "repeats": args.repeats,
           **{f"ms_{k}": round(statistics.median(v), 1) for k, v in times.items()},
           **{f"app_ms_{k}": round(statistics.median(v), 1) for k, v in app.items()},
           "loadavg_1m": round(os.getloadavg()[0], 2)}
    print(json.dumps(out))
    results = ROOT / "benchmarks" / "results" / "next_payload.jsonl"
    with results.open("a") as f:
        f.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
