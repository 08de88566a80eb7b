"""Where a vote's time goes (issue 30, item 7), in process, on a real SQLite file with the real
migrations, without HTTP:

1. ``fsync``: one 4 kB write and fsync on the data directory's disk (what every commit waits for
   under ``PRAGMA synchronous=FULL``);
2. ``vote_tx``: the write transaction of one vote (stamp shown, ``cast_vote``, commit), one after
   another, as configured (synchronous=FULL) and with synchronous=NORMAL beside it (WAL without
   an fsync per commit: what the fsync costs; not a setting the server offers);
3. ``token_read``: the read that authenticates a participant (``participant_by_token``).

Every vote of the server queues on one write lock, so a burst of N simultaneous votes takes at
least N x vote_tx: the last one's latency. The JSON line says that floor for 50 votes beside the
burst target (150 ms) and the paced one (50 ms).

    .venv/bin/python benchmarks/vote_breakdown.py   # -> benchmarks/results/vote_breakdown.jsonl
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

from sqlalchemy import event, select

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from server_load import save_results  # noqa: E402


def fsync_ms(directory: Path, repeats: int) -> list[float]:
    path = directory / "fsync.probe"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT)
    times = []
    try:
        for _ in range(repeats):
            os.write(fd, b"x" * 4096)
            t0 = time.perf_counter()
            os.fsync(fd)
            times.append((time.perf_counter() - t0) * 1000)
    finally:
        os.close(fd)
        path.unlink()
    return times


def vote_transactions(directory: Path, votes: int, synchronous: str) -> tuple[list[float], list[float]]:
    """``(vote transaction ms, token read ms)`` for ``votes`` votes of one open round."""
    from server import services as svc
    from server.db import Database
    from server.migrate import upgrade
    from server.models import Query
    from server.render import Renderer
    from server.worker import Worker

    url = f"sqlite:///{directory / f'votes-{synchronous}.db'}"
    upgrade(url)
    db = Database(url)
    if synchronous != "FULL":
        @event.listens_for(db.engine, "connect")
        def _sync(dbapi_conn, _record):  # noqa: ANN001 - runs after the server's own pragmas
            dbapi_conn.execute(f"PRAGMA synchronous={synchronous}")
        db.engine.dispose()  # connections opened so far had FULL
    per = 20
    names = [f"p{i}" for i in range(-(-votes // per))]
    with db.session() as s:
        study, tokens = svc.create_study(s, "breakdown", names, agents=2, steps=10, pairs_per_participant=per,
                                         iterations=1, validation_per_participant=0)
        sid = study.id
    assert Worker(db, Renderer("scripted")).run_one()
    with db.session() as s:
        svc.start_iteration(s, sid)
    tx, auth = [], []
    for _, token in tokens:
        t0 = time.perf_counter()
        with db.read_session() as r:
            me = svc.participant_by_token(r, token)
            ids = r.scalars(select(Query.id).where(Query.participant_id == me.id).order_by(Query.index)).all()
        auth.append((time.perf_counter() - t0) * 1000)
        for qid in ids[:votes - len(tx)]:
            t0 = time.perf_counter()
            with db.session() as w:
                svc.mark_shown(w, qid)
                svc.cast_vote(w, me, qid, "A", f"r{qid}")
            tx.append((time.perf_counter() - t0) * 1000)
    db.dispose()
    return tx, auth


def summary(times: list[float]) -> dict:
    q = statistics.quantiles(times, n=100)
    return {"p50_ms": round(statistics.median(times), 2), "p90_ms": round(q[89], 2), "n": len(times)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--votes", type=int, default=200, help="votes per measurement (default 200)")
    ap.add_argument("--dir", type=Path, default=None, help="where the SQLite files go (default: a temporary "
                    "folder under data/, on the disk the server's database is on)")
    args = ap.parse_args()
    if args.votes < 20:
        ap.error("--votes must be at least 20")
    base = args.dir or ROOT / "data"
    base.mkdir(parents=True, exist_ok=True)
    out = []
    with tempfile.TemporaryDirectory(dir=base) as tmp:
        tmp = Path(tmp)
        out.append({"benchmark": "fsync", **summary(fsync_ms(tmp, args.votes))})
        for sync in ("FULL", "NORMAL"):
            tx, auth = vote_transactions(tmp, args.votes, sync)
            row = {"benchmark": "vote_tx", "synchronous": sync, **summary(tx)}
            row["burst_floor_50_ms"] = round(50 * row["p50_ms"], 1)
            out.append(row)
            if sync == "FULL":
                out.append({"benchmark": "token_read", **summary(auth)})
    for o in out:
        print(json.dumps(o), flush=True)
    save_results("vote_breakdown", out)


if __name__ == "__main__":
    main()
