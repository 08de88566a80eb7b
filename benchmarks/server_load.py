"""Server speed: vote latency under 50 concurrent participants while the worker renders and
trains, and iteration turnaround under that vote load, with the worker as a thread of the
server and as its own process (``prefnav worker``), and with one commit per vote or group commit
(``PREFNAV_VOTE_BATCH_MAX``), in one run: issue 30's design before and after by default.

For each configuration (``--configs``) a real uvicorn server starts on a fresh SQLite file (loopback):
1. a paper-sized study keeps the worker busy throughout (5 participants x 2 pairs, N_update
   10,000, N_sample 3,500, N_forward 50, 10 agents, 500 steps, the shipped policy if present):
   its participants vote as soon as a round is open, so the worker renders a round, retrains,
   renders the next, ...; each time from a round's last vote to the next round's pairs being
   ready (auto-advance) is one turnaround;
2. meanwhile 50 participants, 4 pairs each (short trajectories), vote from 50 threads in a study
   of their own: p50/p99 of POST /api/me/votes, once as a burst (all at the same instant, back
   to back: the worst case) and once paced (random pauses of up to ``--think`` s between votes),
   each the median over ``--latency-repeats`` fresh studies (one run's p99 is its 2nd-worst vote).
``--idle-worker`` measures the votes without the busy study (the reference of a quiet worker).

Each vote's latency is also split: ``app_p50_ms`` / ``app_p99_ms`` are the app's own share
(its ``Server-Timing`` header, :mod:`server.timing`); the rest is spent before the app has the
request and after it answered (the connection, uvicorn's loop, this process's 50 threads).
``server_cpu_ms_per_vote`` is the server process's CPU time over the run divided by its votes
(each with the ``GET /api/me/next`` before it): in a burst the server is busy throughout, so the
p99 grows with it, and it moves far less with the machine's speed than the latencies do.

Prints one JSON object per measurement and writes them to benchmarks/results/server_load.jsonl.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from importlib.util import find_spec
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
ADMIN = "bench-admin-token-" + uuid.uuid4().hex
H = {"Authorization": f"Bearer {ADMIN}"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A uvicorn server, and in ``worker="process"`` mode a ``prefnav worker`` beside it (as
    ``prefnav serve`` runs them), on one database."""

    def __init__(self, data_dir: Path, controller: str, http: str = "auto", loop: str = "auto",
                 viser_port: int | None = None, worker_poll_s: float = 0.1, gc_freeze: bool | None = None,
                 worker: str = "thread", vote_batch: int | None = None, nice: int | None = None):
        port = _free_port()
        env = {**os.environ, "PREFNAV_DATA_DIR": str(data_dir), "PREFNAV_ADMIN_TOKEN": ADMIN,
               "PREFNAV_CONTROLLER": controller, "PREFNAV_WORKER_POLL_S": str(worker_poll_s),
               "PREFNAV_VISER_PORT": str(viser_port or _free_port()),
               **({} if gc_freeze is None else {"PREFNAV_GC_FREEZE": str(gc_freeze).lower()}),
               **({} if vote_batch is None else {"PREFNAV_VOTE_BATCH_MAX": str(vote_batch)}),
               **({} if nice is None else {"PREFNAV_WORKER_NICE": str(nice)})}
        self.procs = [subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "server.app:create_app", "--factory", "--port", str(port),
             "--log-level", "warning", "--http", http, "--loop", loop],
            env={**env, "PREFNAV_RUN_WORKER": str(worker == "thread").lower()}, cwd=ROOT)]
        self.url = f"http://127.0.0.1:{port}"
        for _ in range(300):
            try:
                if httpx.get(self.url + "/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        else:
            self.stop()
            raise RuntimeError("server did not start")
        if worker == "process":  # after the server has migrated the database, as `prefnav serve` starts it
            self.procs.append(subprocess.Popen([sys.executable, "-m", "prefnav_cli", "worker"], env=env, cwd=ROOT))

    def stop(self) -> None:
        for proc in self.procs:
            proc.terminate()
        for proc in self.procs:
            proc.wait(20)


def wait(url, sid, pred, timeout=600):
    t0 = time.time()
    while time.time() - t0 < timeout:
        st = httpx.get(f"{url}/api/studies/{sid}", headers=H, timeout=30).json()
        if pred(st):
            return st
        if st["job"] and st["job"]["status"] == "failed":
            raise RuntimeError(st["job"]["error"])
        time.sleep(0.05)
    raise TimeoutError(st)


def cpu_seconds(pid: int | None) -> float | None:
    """CPU time (user + system) a process has used so far, from Linux's ``/proc`` (None elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, TypeError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def vote_latency(url: str, participants: int, pairs: int, think_s: float = 0.0, server_pid: int | None = None) -> dict:
    """``think_s`` 0: a burst (all participants vote at the same instant, back to back);
    otherwise each participant starts at a random moment and pauses uniformly up to
    ``think_s`` between votes (real participants watch a pair for over a minute).

    With ``server_pid``, also the server process's CPU time per vote (its ``GET /api/me/next``
    and its ``POST /api/me/votes``, and whatever else the server did meanwhile): a figure that
    the machine's speed moves far less than the latencies, which are what the cores left over."""
    body = {"name": "load", "participants": [f"p{i}" for i in range(participants)], "pairs_per_participant": pairs,
            "iterations": 1, "steps": 20, "agents": 3, "auto_advance": True, "controller": "scripted",
            "optimizer": {"n_update": 100, "n_sample": 2 * participants * pairs, "n_forward": 5}}
    r = httpx.post(url + "/api/studies", json=body, headers=H, timeout=60)
    if r.status_code != 201:
        raise RuntimeError(r.text)
    created = r.json()
    wait(url, created["id"], lambda s: s["state"] == "collecting")
    lat: list[float] = []
    app: list[float] = []  # the app's own share of each vote (Server-Timing)
    phases: list[dict] = []  # and the vote writer's phases of it (server.vote_batch.PHASES)
    errors: list[str] = []
    lock = threading.Lock()
    barrier = threading.Barrier(participants)

    def run(tok):
        try:
            _run(tok)
        except Exception as exc:  # noqa: BLE001 - reported below, never silently dropped
            with lock:
                errors.append(repr(exc))

    def _run(tok):
        pause = np.random.default_rng(int(tok.encode().hex()[:8], 16)).uniform
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {tok}"}, timeout=60) as c:
            barrier.wait()
            for _ in range(pairs):
                if think_s:
                    time.sleep(pause(0, think_s))
                nxt = c.get("/api/me/next").json()
                if nxt["status"] != "pair":
                    return
                t0 = time.perf_counter()
                r = c.post("/api/me/votes", json={"query_id": nxt["query_id"], "choice": "A", "request_id": uuid.uuid4().hex})
                dt = time.perf_counter() - t0
                r.raise_for_status()
                timing = server_timing(r.headers["server-timing"])
                with lock:
                    lat.append(dt * 1000)
                    app.append(timing.pop("app"))
                    phases.append(timing)

    threads = [threading.Thread(target=run, args=(p["token"],)) for p in created["participants"]]
    cpu0 = cpu_seconds(server_pid)
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    cpu1 = cpu_seconds(server_pid)
    if errors:
        raise RuntimeError(f"{len(errors)} participants failed, e.g. {errors[0]}")
    a = np.array(lat)
    return {"benchmark": "vote_latency", "load": f"paced, pauses up to {think_s} s" if think_s else "burst",
            "participants": participants, "votes": len(a),
            "p50_ms": round(float(np.percentile(a, 50)), 2), "p99_ms": round(float(np.percentile(a, 99)), 2),
            "max_ms": round(float(a.max()), 2),
            "app_p50_ms": round(float(np.percentile(app, 50)), 2), "app_p99_ms": round(float(np.percentile(app, 99)), 2),
            **phase_figures(phases, lat),
            **({} if cpu0 is None or cpu1 is None else {"server_cpu_ms_per_vote": round(1000 * (cpu1 - cpu0) / len(a), 3)})}


def server_timing(header: str) -> dict[str, float]:
    """``Server-Timing``'s metrics (:mod:`server.timing`): each ``dur`` in ms, and ``vote-batch``'s
    ``desc`` (how many ballots shared the vote's transaction) as a number."""
    out = {}
    for item in header.split(", "):
        name, *params = item.split(";")
        kv = dict(p.split("=", 1) for p in params)
        out[name] = float(kv["dur"]) if "dur" in kv else float(kv["desc"].strip('"'))
    return out


def phase_figures(phases: list[dict], lat: list[float]) -> dict:
    """p50 / p99 of each vote-writer phase, and the phases of the slowest 2 % of the votes (the
    p99 is among them: what its time was spent on)."""
    names = sorted({k for p in phases for k in p})
    out = {}
    for name in names:
        v = np.array([p.get(name, np.nan) for p in phases])
        out[f"{name}_p50"] = round(float(np.nanpercentile(v, 50)), 2)
        out[f"{name}_p99"] = round(float(np.nanpercentile(v, 99)), 2)
    slow = np.argsort(lat)[-max(1, len(lat) // 50):]
    out["slowest_2pct"] = {name: round(float(np.nanmean([phases[i].get(name, np.nan) for i in slow])), 2)
                           for name in names}
    return out


PAPER_STUDY = "5 participants x 2 pairs, 10 agents, 500 steps, paper Algorithm 2 hyperparameters"


def _vote_round(url: str, participants: list[dict]) -> float:
    """Every open pair of the study answered "A"; returns when the last vote was acknowledged."""
    last = time.perf_counter()
    for p in participants:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {p['token']}"}, timeout=60) as c:
            while (nxt := c.get("/api/me/next").json())["status"] == "pair":
                c.post("/api/me/votes", json={"query_id": nxt["query_id"], "choice": "A",
                                               "request_id": uuid.uuid4().hex}).raise_for_status()
                last = time.perf_counter()
    return last


class BusyStudy(threading.Thread):
    """A paper-sized study whose rounds are answered as soon as they open, so that the worker
    renders and retrains without pause; ``times`` are its turnarounds (last vote of a round to the
    next round's pairs ready). Ten rounds, then a fresh study, until ``stop`` is set."""

    def __init__(self, url: str, controller: str):
        super().__init__(daemon=True)
        self.url, self.controller = url, controller
        self.stop, self.times, self.error = threading.Event(), [], None
        self.first_round = threading.Event()

    def run(self) -> None:
        try:
            self._run()
        except Exception as exc:  # noqa: BLE001 - reported by the caller
            self.error = exc
            self.first_round.set()

    def _run(self) -> None:
        n = 0
        while not self.stop.is_set():
            body = {"name": f"busy {n}", "participants": [f"p{i}" for i in range(5)], "iterations": 10,
                    "auto_advance": True, "seed": n, "controller": self.controller}
            created = httpx.post(self.url + "/api/studies", json=body, headers=H, timeout=60).json()
            sid, n = created["id"], n + 1
            wait(self.url, sid, lambda s: s["state"] == "collecting")
            self.first_round.set()
            for it in range(2, 11):
                last = _vote_round(self.url, created["participants"])
                wait(self.url, sid, lambda s, it=it: s["state"] == "collecting" and s["iteration"] == it)
                self.times.append(time.perf_counter() - last)
                if self.stop.is_set():
                    return


def turnaround_result(times: list[float], controller: str, under: str) -> dict:
    return {"benchmark": "iteration_turnaround", "controller": controller, "repeats": len(times), "under": under,
            "median_s": round(float(np.median(times)), 2), "max_s": round(float(np.max(times)), 2),
            "all_s": [round(t, 2) for t in times], "settings": PAPER_STUDY}


def measure(url: str, controller: str, args, busy: bool, server_pid: int | None = None) -> list[dict]:
    """The vote-latency loads (with the busy study running unless ``busy`` is off), then the
    busy study's turnarounds until ``args.repeats`` are in."""
    out = []
    study = BusyStudy(url, controller) if busy else None
    if study is not None:
        study.start()
        study.first_round.wait()
        if study.error:
            raise study.error
    for think in () if args.skip_latency else (0.0, args.think):
        runs = [vote_latency(url, args.participants, args.pairs, think, server_pid) for _ in range(args.latency_repeats)]
        figures = [k for k, v in runs[0].items() if isinstance(v, float) and all(k in r for r in runs)]
        out.append({**runs[0], "worker_busy": busy, "repeats": len(runs),
                    **{k: round(float(np.median([r[k] for r in runs])), 2) for k in figures},
                    "p99_ms_each": [r["p99_ms"] for r in runs],
                    "slowest_2pct": [r["slowest_2pct"] for r in runs]})
        print(json.dumps(out[-1]), flush=True)
    if study is not None:
        under = "the vote loads above" if not args.skip_latency else "no other load"
        while len(study.times) < args.repeats and study.is_alive():
            time.sleep(0.2)
        study.stop.set()
        study.join(600)
        if study.error:
            raise study.error
        if not args.skip_turnaround:
            out.append(turnaround_result(study.times, controller, under))
            print(json.dumps(out[-1]), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--participants", type=int, default=50)
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3, help="turnarounds of the busy study to take the median of (at least)")
    ap.add_argument("--latency-repeats", type=int, default=3, help="vote-latency runs per load (median of each figure)")
    ap.add_argument("--think", type=float, default=2.0, help="longest pause between a participant's votes (paced load)")
    ap.add_argument("--configs", default="thread:1,process:64",
                    help="servers to measure in turn, WORKER:BATCH[:NICE] each: the worker as a `thread` of the server or "
                         "its own `process` (prefnav worker), the most votes per transaction (1: one commit per "
                         "vote), and a process worker's niceness (PREFNAV_WORKER_NICE; default 0). Default: issue 30's "
                         "design before (thread:1) and after (process:64)")
    ap.add_argument("--idle-worker", action="store_true", help="measure the votes without the busy study (no turnaround)")
    ap.add_argument("--skip-turnaround", action="store_true")
    ap.add_argument("--skip-latency", action="store_true", help="measure only the iteration turnaround")
    ap.add_argument("--http", default="auto", help="uvicorn's HTTP implementation (auto: httptools when installed)")
    ap.add_argument("--loop", default="auto", help="uvicorn's event loop (auto: uvloop when installed)")
    ap.add_argument("--client-nice", type=int, default=0,
                    help="niceness of this load generator's threads (0-19; Linux), the servers keeping theirs: "
                         "participants' browsers do not share the server's cores, these 50 threads do")
    ap.add_argument("--controller", default=None, help="policy or scripted (default: policy if the checkpoint exists)")
    args = ap.parse_args()
    for name in ("repeats", "latency_repeats", "participants", "pairs"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be at least 1")
    try:
        configs = [(w, int(b), int(rest[0]) if rest else None)
                   for w, b, *rest in (c.split(":") for c in args.configs.split(","))]
        assert all(w in ("thread", "process") and b >= 1 and (n is None or (w == "process" and 0 <= n <= 19))
                   for w, b, n in configs)
    except (ValueError, AssertionError):
        ap.error(f"--configs {args.configs!r}: expected WORKER:BATCH[:NICE] items such as thread:1,process:64,process:64:0 "
                 "(NICE 0-19, process workers only)")
    if not 0 <= args.client_nice <= 19:
        ap.error("--client-nice must be 0-19")
    if args.skip_latency and (args.skip_turnaround or args.idle_worker):
        ap.error("--skip-latency with --skip-turnaround or --idle-worker leaves nothing to measure")
    from policies.policy import DEFAULT_CHECKPOINT

    controller = args.controller or ("policy" if DEFAULT_CHECKPOINT.is_file() else "scripted")
    out = []
    # The load's own full garbage collections (this process imported torch above) would stall its
    # 50 threads and be counted as server latency; a browser has none of that.
    gc.collect()
    gc.freeze()
    for mode, batch, nice in configs:
        with tempfile.TemporaryDirectory() as tmp:
            server = Server(Path(tmp), controller, args.http, args.loop, worker=mode, vote_batch=batch, nice=nice)
            try:
                niceness = {} if mode == "thread" else {"worker_nice": 0 if nice is None else nice}
                measured = at_niceness(args.client_nice, lambda: measure(server.url, controller, args, busy=not args.idle_worker,
                                                                               server_pid=server.procs[0].pid))
                out += [{**o, "worker": mode, "vote_batch_max": batch, **niceness, "client_nice": args.client_nice}
                        for o in measured]
            finally:
                server.stop()
    # What "auto" resolved to: uvicorn takes httptools and uvloop when they are installed.
    http = args.http if args.http != "auto" else ("httptools" if find_spec("httptools") else "h11")
    loop = args.loop if args.loop != "auto" else ("uvloop" if find_spec("uvloop") else "asyncio")
    for o in out:
        o["http"], o["loop"] = http, loop
    save_results("server_load", out)


def at_niceness(niceness: int, fn):
    """``fn()`` in a thread ``niceness`` nicer than this one, as are the threads it starts (on Linux
    a thread's niceness is its own and its new threads inherit it); the servers, started from
    this thread, keep theirs."""
    result: dict = {}

    def run():
        try:
            if niceness:
                tid = threading.get_native_id()
                os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + niceness)
            result["out"] = fn()
        except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
            result["error"] = exc

    t = threading.Thread(target=run)
    t.start()
    t.join()
    if "error" in result:
        raise result["error"]
    return result["out"]


def save_results(name: str, out: list[dict]) -> None:
    """Appends to ``benchmarks/results/<name>.jsonl``, each line with the load average, the date
    and the commit measured (``+`` if the tree had changes outside benchmarks/results): the file
    keeps every earlier run."""
    load = os.getloadavg()[0]
    res = ROOT / "benchmarks" / "results" / f"{name}.jsonl"
    res.parent.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "describe", "--always"], cwd=ROOT, capture_output=True, text=True).stdout.strip() or None
    # ``+``: the tree differed from the commit, results files aside (an earlier run appending
    # to them changes no code that is measured).
    changed = subprocess.run(["git", "status", "--porcelain", "--", ".", ":!benchmarks/results"], cwd=ROOT,
                             capture_output=True, text=True).stdout.strip()
    if commit and changed:
        commit += "+"
    stamp = {"loadavg_1m": round(load, 2), "date": time.strftime("%Y-%m-%d", time.gmtime()), "commit": commit}
    with res.open("a") as f:
        f.writelines(json.dumps({**o, **stamp}) + "\n" for o in out)


if __name__ == "__main__":
    main()
