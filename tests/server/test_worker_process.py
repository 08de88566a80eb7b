"""The worker as its own process (issue 30, item 7): `prefnav serve` keeps one `prefnav worker`
beside itself, starts it again when it dies and takes it down when the server dies; a worker of
its own serves an API-only server; it never touches a database its server has not migrated."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from tests.server.conftest import ADMIN, ServerProcess, create_study, free_port, wait_for

FAST = {"PREFNAV_CONTROLLER": "scripted", "PREFNAV_STUDY_STEPS": "20", "PREFNAV_STUDY_AGENTS": "2",
        "PREFNAV_VISER_ENABLED": "false"}


def worker_children(parent: int) -> list[int]:
    """Pids of the `prefnav worker` processes whose parent is ``parent`` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        state = stat.rsplit(")", 1)[1].split()[0]
        if ppid == parent and state != "Z" and b"prefnav_cli" in argv and b"worker" in argv:
            found.append(int(entry.name))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def until(pred, timeout_s: float, what: str):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"not within {timeout_s:g} s: {what}")


class Serve(ServerProcess):
    def argv(self) -> list[str]:
        return [sys.executable, "-m", "prefnav_cli", "serve"]


def test_serve_keeps_its_worker_in_a_process_of_its_own(tmp_path):
    srv = Serve(tmp_path, {**FAST, "PREFNAV_WORKER_NICE": "5", "PREFNAV_WORKER_THREADS": "3"}).start()
    try:
        first = until(lambda: worker_children(srv.proc.pid), 60, "a worker child of `prefnav serve`")
        assert len(first) == 1
        until(lambda: os.getpriority(os.PRIO_PROCESS, first[0]) == min(19, os.getpriority(os.PRIO_PROCESS, srv.proc.pid) + 5),
              30, "the worker 5 nicer than its server (PREFNAV_WORKER_NICE)")
        sid = create_study(srv.url, ["ann"])["id"]
        wait_for(srv.url, sid, lambda st: st["prepared"] >= 1, timeout=180)  # its first round rendered by the worker process
        assert "torch threads 3)" in srv.log()  # PREFNAV_WORKER_THREADS, as torch reports it

        os.kill(first[0], signal.SIGKILL)
        second = until(lambda: [p for p in worker_children(srv.proc.pid) if p != first[0]], 30,
                       "a new worker after the first was killed")
        assert "the worker exited with -9" in srv.log()
        sid2 = create_study(srv.url, ["bea"])["id"]
        wait_for(srv.url, sid2, lambda st: st["prepared"] >= 1, timeout=180)

        srv.kill()  # SIGKILL: the server cannot stop its worker itself
        until(lambda: not alive(second[0]), 30, "the worker ending with its server")
    finally:
        srv.stop()
        for pid in worker_children(os.getpid()):
            os.kill(pid, signal.SIGKILL)


def test_a_worker_of_its_own_serves_an_api_only_server(tmp_path):
    srv = ServerProcess(tmp_path, {**FAST, "PREFNAV_RUN_WORKER": "false"}).start()
    worker = None
    try:
        sid = create_study(srv.url, ["ann", "bob"])["id"]
        time.sleep(2)
        assert httpx.get(f"{srv.url}/api/studies/{sid}", headers={"Authorization": f"Bearer {ADMIN}"}).json()["prepared"] == 0
        worker = subprocess.Popen([sys.executable, "-m", "prefnav_cli", "worker"], env=srv.env,
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        wait_for(srv.url, sid, lambda st: st["prepared"] >= 1, timeout=180)
        worker.send_signal(signal.SIGTERM)
        out, _ = worker.communicate(timeout=30)
        assert worker.returncode == 0, out.decode(errors="replace")
        assert b"prefnav worker: serving jobs of" in out
        assert b"torch threads 1)" in out  # PREFNAV_WORKER_THREADS' default: the server keeps a core
    finally:
        if worker is not None and worker.poll() is None:
            worker.kill()
        srv.stop()


def test_the_worker_waits_for_its_server_to_migrate(tmp_path):
    env = {**os.environ, "PREFNAV_DATA_DIR": str(tmp_path), "PREFNAV_DB_WAIT_S": "1", "PREFNAV_PORT": str(free_port())}
    env.pop("PREFNAV_DATABASE_URL", None)
    done = subprocess.run([sys.executable, "-m", "prefnav_cli", "worker"], env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 1
    assert "schema revision none" in done.stderr and "`prefnav serve` migrates it" in done.stderr
    # It created no tables of its own: the file holds no alembic_version the server would trust.
    import sqlite3

    db = tmp_path / "prefnav.db"
    if db.exists():
        with sqlite3.connect(db) as conn:
            assert not conn.execute("SELECT name FROM sqlite_master WHERE name='alembic_version'").fetchall()

