"""What each participant request costs the server in CPU time: the figure a burst of votes is
bound by (``benchmarks/server_load.py``: with 50 voters at once the server is busy throughout,
and its p99 follows ``server_cpu_ms_per_vote``).

A real uvicorn server on a fresh SQLite file with a ``prefnav worker`` beside it, as
``benchmarks/server_load.py`` starts it; one client asks, one request at a time, so that nothing
waits for anything else: ``GET /api/health`` (the app's floor: routing, middleware, a sync
route's hop to the thread pool, one session), ``GET /api/me`` (a token check and the study),
``GET /api/me/next`` of a pair shown before (the pair read, nothing stamped) and a vote cycle
(the next pair, first shown then, and ``POST /api/me/votes``: two write transactions). Each
figure is the server process's CPU time (Linux ``/proc``) over ``--requests`` requests divided
by them, the least of ``--repeats`` rounds: other work on the machine only ever adds to it.

Prints one JSON object and appends it to benchmarks/results/request_cost.jsonl::

    python benchmarks/request_cost.py [--requests 150] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import uuid
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent))
from server_load import H, Server, cpu_seconds, save_results, wait  # noqa: E402

#: A participant's pairs (a study's most): the votes of one round.
PAIRS = 20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--requests", type=int, default=150, help="requests per round of each read (default 150)")
    ap.add_argument("--repeats", type=int, default=3, help="rounds of each, the least counts (default 3)")
    args = ap.parse_args()
    if args.requests < 1 or not 1 <= args.repeats <= 20:
        ap.error("--requests must be at least 1 and --repeats 1-20")
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp), "scripted", worker="process", vote_batch=64)
        try:
            out = measure(server, args.requests, args.repeats)
        finally:
            server.stop()
    print(json.dumps(out), flush=True)
    save_results("request_cost", [out])


def measure(server: Server, requests: int, repeats: int) -> dict:
    # One participant per round of votes (and one to warm up): each votes on all their pairs.
    body = {"name": "cost", "participants": [f"p{i}" for i in range(repeats + 1)], "pairs_per_participant": PAIRS,
            "iterations": 1, "steps": 20, "agents": 3, "auto_advance": True, "controller": "scripted",
            "optimizer": {"n_update": 100, "n_sample": 2 * PAIRS * (repeats + 1), "n_forward": 5}}
    r = httpx.post(server.url + "/api/studies", json=body, headers=H, timeout=60)
    if r.status_code != 201:
        raise RuntimeError(r.text)
    created = r.json()
    wait(server.url, created["id"], lambda s: s["state"] == "collecting")
    pid = server.procs[0].pid
    clients = [httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {p['token']}"}, timeout=60)
               for p in created["participants"]]

    def vote_cycle(client: httpx.Client) -> None:
        nxt = client.get("/api/me/next").json()
        client.post("/api/me/votes", json={"query_id": nxt["query_id"], "choice": "A",
                                           "request_id": uuid.uuid4().hex}).raise_for_status()

    def cost(fn, n: int) -> float:
        """The least CPU per call over the rounds; ``fn(k)`` for the k-th round (0: warming up)."""
        fn(0)  # the first of each kind loads what it needs
        rounds = []
        for k in range(1, repeats + 1):
            before = cpu_seconds(pid)
            for _ in range(n):
                fn(k)
            rounds.append(1000 * (cpu_seconds(pid) - before) / n)
        return round(min(rounds), 3)

    me = clients[0]
    try:
        return {"benchmark": "request_cost", "unit": "server CPU ms per request (least of the rounds)",
                "requests": requests, "repeats": repeats,
                "health": cost(lambda _: me.get("/api/health").raise_for_status(), requests),
                "me": cost(lambda _: me.get("/api/me").raise_for_status(), requests),
                "next_shown_pair": cost(lambda _: me.get("/api/me/next").raise_for_status(), requests),
                # A cycle: its pair's first showing, then the vote; one participant's pairs a round.
                "vote_cycle": cost(lambda k: vote_cycle(clients[k]), PAIRS - 1), "vote_cycles": PAIRS - 1}
    finally:
        for c in clients:
            c.close()


if __name__ == "__main__":
    main()
