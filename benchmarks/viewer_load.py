"""Participant viewer speed: how many browsers the viser viewer can play back at once.

Participants watch and vote through the viser viewer (``server/viewer.py``): one playback
thread in the server moves every connected client's robots at ``FPS`` frames per second. This
starts a real server (uvicorn + viser, fresh SQLite file, loopback), renders one 500-step pair
of 10 robots per side for each participant, and for each load level connects that many
websocket clients that speak viser's wire protocol (what the bundled browser client does,
without drawing anything): each presses **Play** at 1x and the clients count, for
``--window`` seconds, the frames in which their robots moved.

Per level: the frame rate each client received (median and worst client, against ``FPS``),
the bytes per second each received, the server process's CPU use in cores, and the latency of
``GET /api/health`` polled every 0.1 s meanwhile (the API shares the process and its GIL). The clients
run in this process on the same machine, so at high levels they compete with the server for
the two cores; their own CPU use is reported beside the server's.

Prints one JSON object per level and writes them to benchmarks/results/viewer_load.jsonl::

    python benchmarks/viewer_load.py [--levels 1 5 10 20 50] [--window 10]
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import websockets

from server_load import ROOT, H, Server, _free_port, save_results, wait

sys.path.insert(0, str(ROOT))
from server.config import Settings  # noqa: E402
from server.viewer import FPS, VISER_VERSION  # noqa: E402
from sim.env import DT  # noqa: E402
from tests.viser_client import camera, decode, gui_uuid, moved_robots, set_value  # noqa: E402

CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


async def participant(viser_port: int, token: str, start: asyncio.Event, window: float, out: dict) -> None:
    """One browser: connect, wait for the pair, press Play when told, count frames for ``window`` s."""
    uri = f"ws://127.0.0.1:{viser_port}/{token}"
    async with websockets.connect(uri, subprotocols=[f"viser-v{VISER_VERSION}"], max_size=None,
                                  open_timeout=60) as ws:
        await ws.send(camera())
        play = None
        while play is None:
            play = gui_uuid(decode(await asyncio.wait_for(ws.recv(), 120)), "GuiButtonMessage", "Play")
        out["ready"] = True
        await start.wait()
        await ws.send(set_value(play))
        frames, nbytes, t0 = 0, 0, None
        while True:
            raw = await ws.recv()
            now = time.perf_counter()
            if t0 is None:
                if moved_robots(decode(raw)):
                    t0 = now  # playback started: the window opens at the first moving frame
                continue
            if now - t0 >= window:
                break
            nbytes += len(raw)
            frames += moved_robots(decode(raw))
        out.update(fps=frames / window, bytes_per_s=nbytes / window)


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime + stime


def own_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def probe_api(url: str, stop: threading.Event, out: list[float]) -> None:
    """``GET /api/health`` (one database read) every 0.1 s: what the viewer leaves the API."""
    with httpx.Client(timeout=30) as client:
        while not stop.wait(0.1):
            t0 = time.perf_counter()
            client.get(url + "/api/health").raise_for_status()
            out.append((time.perf_counter() - t0) * 1e3)


async def level(viser_port: int, url: str, tokens: list[str], window: float, server_pid: int) -> dict:
    start = asyncio.Event()
    outs = [{} for _ in tokens]
    tasks = [asyncio.create_task(participant(viser_port, t, start, window, o)) for t, o in zip(tokens, outs)]
    while not all(o.get("ready") for o in outs):
        for t in tasks:
            if t.done():
                t.result()  # a client that stopped before starting: re-raises what went wrong
        await asyncio.sleep(0.1)
    await asyncio.sleep(1.0)  # let the connection burst settle before measuring
    c0, own0, t0 = cpu_s(server_pid), own_cpu_s(), time.perf_counter()
    stop, api_ms = threading.Event(), []
    prober = threading.Thread(target=probe_api, args=(url, stop, api_ms), daemon=True)
    prober.start()
    start.set()
    await asyncio.gather(*tasks)
    wall = time.perf_counter() - t0
    stop.set()
    prober.join()
    fps = np.array([o["fps"] for o in outs])
    return {"benchmark": "viewer_playback", "clients": len(tokens), "target_fps": FPS, "window_s": window,
            "fps_median": round(float(np.median(fps)), 2), "fps_worst": round(float(fps.min()), 2),
            "kB_per_s_per_client": round(float(np.median([o["bytes_per_s"] for o in outs])) / 1e3, 1),
            "server_cpu_cores": round((cpu_s(server_pid) - c0) / wall, 2),
            "clients_cpu_cores": round((own_cpu_s() - own0) / wall, 2),
            "api_health_p50_ms": round(float(np.percentile(api_ms, 50)), 2),
            "api_health_p99_ms": round(float(np.percentile(api_ms, 99)), 2)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--levels", type=int, nargs="+", default=[1, 5, 10, 20, 50],
                    help="numbers of participants playing at once")
    ap.add_argument("--window", type=float, default=10.0, help="seconds each client counts frames")
    ap.add_argument("--steps", type=int, default=500, help="steps per trajectory (75 s at 1x for 500)")
    args = ap.parse_args()
    if any(n < 1 for n in args.levels):
        ap.error("--levels must all be at least 1")
    if not 1.0 <= args.window <= args.steps * DT - 5:
        ap.error(f"--window must be between 1 and {args.steps * DT - 5:.0f} s (the playback of --steps, less 5 s)")
    names = [f"p{i}" for i in range(sum(args.levels))]
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        viser_port = _free_port()
        # The scripted controller renders faster than the policy; the viewer's cost does not depend on it.
        server = Server(Path(tmp), "scripted", viser_port=viser_port,
                        worker_poll_s=Settings.model_fields["worker_poll_s"].default)
        url, pid = server.url, server.procs[0].pid
        try:
            r = httpx.post(url + "/api/studies", headers=H, timeout=60,
                           json={"name": "viewer load", "participants": names, "pairs_per_participant": 1,
                                 "steps": args.steps, "agents": 10, "iterations": 2, "controller": "scripted"})
            r.raise_for_status()
            study = r.json()
            wait(url, study["id"], lambda s: s["prepared"] >= 1, timeout=1800)
            httpx.post(f"{url}/api/studies/{study['id']}/iterations", headers=H, timeout=60).raise_for_status()
            tokens = [p["token"] for p in study["participants"]]
            at = 0
            for n in args.levels:
                out.append(asyncio.run(level(viser_port, url, tokens[at:at + n], args.window, pid)))
                at += n
                print(json.dumps(out[-1]), flush=True)
        finally:
            server.stop()
    save_results("viewer_load", out)


if __name__ == "__main__":
    main()
