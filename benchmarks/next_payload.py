"""What storing each pair's participant payload at render saves per request: ``GET /api/me/next``
for the study's default pair (10 robots, 500 steps per side) sent gzipped from the sides the
worker stored gzip-ready (migration 0009: nothing big compressed per request), against the same
answer from sides stored as migration 0008 did (zlib: inflated, then compressed whole at level 9
by Starlette's GZipMiddleware) and built from the trajectories' files (as every pair was before
0008, and a pair rendered before it still is, gzipped by the middleware too).

In process (the real app, Starlette's TestClient, a fresh SQLite file): three participants'
pairs, one of each kind, asked for in turn with gzip (as a browser asks), and the gzip-ready one
also without (``identity``: inflated, sent plain), so that whatever else the machine runs weighs
on all alike. Medians of ``--repeats`` requests each, whole (``ms_*``) and the app's share
(``app_ms_*``, its Server-Timing), and the bytes on the wire (``bytes_*``; the pairs differ,
so ``bytes_gzip_ready_pair_at_level9`` is the gzip-ready pair as the middleware compressed it). That the ways answer
the same JSON is tests/server/test_stored_payload.py's and test_gzip_ready_payload.py's.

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
sys.path.insert(0, str(ROOT / "benchmarks"))

from server_load import save_results, server_timing  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--controller", default="scripted", choices=["scripted", "policy"])
    args = ap.parse_args()

    import gzip
    import zlib

    from server.models import Trajectory as TrajRow
    from server.render import Renderer, side_json
    from server.worker import Worker
    from tests.server.conftest import ADMIN, bearer
    from tests.server.inproc import app_client

    with tempfile.TemporaryDirectory() as tmp, app_client(Path(tmp)) as client:
        study = {"name": "stored", "participants": ["ann", "bob", "cal"], "agents": 10, "steps": 500, "iterations": 1,
                 "pairs_per_participant": 1, "controller": args.controller}
        created = client.post("/api/studies", json=study, headers=bearer(ADMIN)).json()
        assert Worker(client.app.state.db, Renderer(args.controller)).run_one()
        client.post(f"/api/studies/{created['id']}/iterations", headers=bearer(ADMIN)).raise_for_status()
        ready, built, z0008 = (bearer(p["token"]) for p in created["participants"])
        for who, payload in ((built, lambda data: None), (z0008, lambda data: zlib.compress(side_json(data), 6))):
            first = client.get("/api/me/next", headers=who).json()
            with client.app.state.db.session() as s:  # bob's pair: no payload; cal's: 0008's format
                for side in "AB":
                    row = s.get(TrajRow, first[side]["trajectory_id"])
                    row.payload = payload(row.data)
        asks = {"gzip_ready": (ready, "gzip"), "stored_0008": (z0008, "gzip"), "built": (built, "gzip"),
                "identity": (ready, "identity")}
        times = {name: [] for name in asks}
        app = {name: [] for name in asks}
        wire = {}
        for _ in range(args.repeats):
            for name, (who, encoding) in asks.items():
                t0 = time.perf_counter()
                r = client.get("/api/me/next", headers={**who, "Accept-Encoding": encoding})
                times[name].append((time.perf_counter() - t0) * 1e3)
                assert r.status_code == 200 and r.json()["status"] == "pair"
                assert (r.headers.get("content-encoding") == "gzip") == (encoding == "gzip")
                app[name].append(server_timing(r.headers["server-timing"])["app"])  # a first showing adds its phases
                wire[name] = r.num_bytes_downloaded
                if name == "identity":  # the same pair as the middleware would have sent it (level 9)
                    wire["gzip_ready_pair_at_level9"] = len(gzip.compress(r.content, 9, mtime=0))
    out = {"benchmark": "next_payload", "controller": args.controller, "agents": 10, "steps": 500,
           "repeats": args.repeats,
           **{f"ms_{k}": round(statistics.median(v), 1) for k, v in times.items()},
           **{f"app_ms_{k}": round(statistics.median(v), 1) for k, v in app.items()},
           **{f"bytes_{k}": v for k, v in wire.items()}, "niceness": os.nice(0)}
    print(json.dumps(out))
    save_results("next_payload", [out])


if __name__ == "__main__":
    main()
