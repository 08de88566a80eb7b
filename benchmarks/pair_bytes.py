"""Bytes per pair on the wire: GET /api/me/next as the study's default pair (10 robots, 500
steps per side) and the policy or scripted controller render it.

For one pair, in process (the real app, Starlette's TestClient, a fresh SQLite file):

- ``before``: the payload as it was sent before issue 33 item 5 (poses to 3 decimals, no
  compression, sent whole at every call until the vote);
- ``identity``: the payload now without compression (poses to 2 decimals);
- ``gzip``: what a browser (Accept-Encoding: gzip) receives now;
- ``again_304``: a repeated call with If-None-Match (the body is empty; headers not counted).

Prints one JSON object and writes it to benchmarks/results/pair_bytes.jsonl::

    python benchmarks/pair_bytes.py [--controller scripted] [--agents 10] [--steps 500]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="scripted", choices=["scripted", "policy"])
    ap.add_argument("--agents", type=int, default=10)
    ap.add_argument("--steps", type=int, default=500)
    args = ap.parse_args()

    from server.api import svc
    from server.models import Query
    from server.render import Renderer, participant_view
    from server.worker import Worker
    from sim.trajectory import Trajectory
    from server.models import Trajectory as TrajRow
    from tests.server.conftest import ADMIN, bearer
    from tests.server.inproc import app_client

    with tempfile.TemporaryDirectory() as tmp, app_client(Path(tmp)) as client:
        study = {"name": "bytes", "participants": ["ann", "bob"], "agents": args.agents, "steps": args.steps,
                 "iterations": 1, "pairs_per_participant": 1, "controller": args.controller}
        created = client.post("/api/studies", json=study, headers=bearer(ADMIN)).json()
        assert Worker(client.app.state.db, Renderer(args.controller)).run_one()
        client.post(f"/api/studies/{created['id']}/iterations", headers=bearer(ADMIN))
        me = bearer(created["participants"][0]["token"])

        t0 = time.perf_counter()
        plain = client.get("/api/me/next", headers={**me, "Accept-Encoding": "identity"})
        t_plain = time.perf_counter() - t0
        t0 = time.perf_counter()
        gz = client.get("/api/me/next", headers={**me, "Accept-Encoding": "gzip"})
        t_gz = time.perf_counter() - t0
        t0 = time.perf_counter()
        again = client.get("/api/me/next", headers={**me, "Accept-Encoding": "gzip", "If-None-Match": gz.headers["etag"]})
        t_again = time.perf_counter() - t0
        assert plain.status_code == gz.status_code == 200 and again.status_code == 304

        # The payload as the route built it before: participant_view unchanged, no ETag.
        pair = plain.json()
        with client.app.state.db.read_session() as r:
            q = r.get(Query, pair["query_id"])
            old_sides = {}
            for name, tid in zip("AB", svc.sides(q)):
                old_sides[name] = {"trajectory_id": tid, **participant_view(Trajectory.from_bytes(r.get(TrajRow, tid).data))}
        before = {k: v for k, v in pair.items() if k not in ("A", "B")} | old_sides
        before_bytes = len(json.dumps(before, separators=(",", ":")).encode())

    out = {"benchmark": "pair_bytes", "controller": args.controller, "agents": args.agents, "steps": args.steps,
           "before": before_bytes, "identity": len(plain.content), "gzip": gz.num_bytes_downloaded,
           "again_304": again.num_bytes_downloaded, "gzip_vs_before": round(gz.num_bytes_downloaded / before_bytes, 3),
           "ms_identity": round(t_plain * 1e3, 1), "ms_gzip": round(t_gz * 1e3, 1), "ms_304": round(t_again * 1e3, 1)}
    print(json.dumps(out))
    results = ROOT / "benchmarks" / "results" / "pair_bytes.jsonl"
    results.parent.mkdir(exist_ok=True)
    results.write_text(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
