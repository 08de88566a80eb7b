"""The background worker as its own process (``prefnav worker``), and ``prefnav serve``'s keeper of it.

Why a process: rendering a pair (the simulator in Python and numpy) and retraining the utility
net hold the GIL for most of their time, and while the worker was a thread of the server every
vote that arrived then waited for the interpreter (issue 30, item 7; benchmarks/server_load.py
measures both). The worker needs nothing from the server but the database: it claims jobs
there, so ``prefnav serve`` starts one beside itself and a deployment may run it as a service of
its own (docker-compose.yml). It never migrates: it waits until the server has brought the
schema to head, so that two processes never run Alembic at once.
"""
from __future__ import annotations

import gc
import logging
import os
import signal
import subprocess
import sys
import threading
import time

from sqlalchemy import create_engine, text
from sqlalchemy.exc import OperationalError, ProgrammingError

from server.config import Settings
from server.db import Database
from server.migrate import DatabaseUnreachable, alembic_config, wait_for_database
from server.render import Renderer
from server.worker import Worker

log = logging.getLogger("prefnav.worker")

#: A worker that died is started again after this wait, doubled per quick death, at most 60 s.
RESTART_WAIT_S = 1.0


def head_revision() -> str:
    from alembic.script import ScriptDirectory

    return ScriptDirectory.from_config(alembic_config("sqlite://")).get_current_head()


def wait_for_schema(url: str, timeout_s: float, poll_s: float = 0.5) -> None:
    """Block until the database's Alembic revision is this code's head.

    Raises:
        DatabaseUnreachable: not at head within ``timeout_s`` (the message says which revision it
            is at, and that ``prefnav serve`` migrates it).
    """
    head = head_revision()
    engine = create_engine(url)
    deadline = time.monotonic() + timeout_s
    current = None
    try:
        while True:
            try:
                with engine.connect() as conn:
                    current = conn.execute(text("SELECT version_num FROM alembic_version")).scalar()
            except (OperationalError, ProgrammingError):  # no table yet: the server has not migrated
                current = None
            if current == head:
                return
            if time.monotonic() + poll_s > deadline:
                raise DatabaseUnreachable(
                    f"the database is at schema revision {current or 'none'}, this worker needs {head}; "
                    f"`prefnav serve` migrates it at its start (waited {timeout_s:g} s)")
            time.sleep(poll_s)
    finally:
        engine.dispose()


def run(settings: Settings, stop: threading.Event | None = None) -> None:
    """Run the worker loop in this thread until ``stop`` is set or SIGTERM/SIGINT arrives.

    A job interrupted by a signal is left marked running; the next worker's start queues it again
    (every job stores its results in one final transaction, so a half-run attempt leaves nothing).
    It waits up to ``PREFNAV_DB_WAIT_S`` for the database, then as long again for its schema.
    """
    _lower_priority(settings.worker_nice)
    threads = limit_torch_threads(settings.worker_threads)
    wait_for_database(settings.url, settings.db_wait_s)
    wait_for_schema(settings.url, settings.db_wait_s)
    db = Database(settings.url)
    worker = Worker(db, Renderer(settings.controller, settings.policy), attempts=settings.job_attempts,
                    poll_s=settings.worker_poll_s, retry_delay_s=settings.job_retry_delay_s)
    if stop is not None:
        worker.stop = stop
    try:
        worker.renderer.controller  # noqa: B018 - loaded before the first job, so its time is not a job's
    except Exception:  # noqa: BLE001 - as in the server: the first job fails with it and the dashboard shows it
        log.exception("could not load the controller at start")
    if settings.gc_freeze:
        gc.collect()
        gc.freeze()  # torch and the policy live as long as the process: kept out of full collections
    worker.start_reset()
    print(f"prefnav worker: serving jobs of {db.engine.url.render_as_string(hide_password=True)} "
          f"(pid {os.getpid()}, polling every {settings.worker_poll_s:g} s, torch threads {threads})", flush=True)
    try:
        worker._loop()
    finally:
        db.dispose()


def limit_torch_threads(threads: int) -> int:
    """Torch's threads for this process (``PREFNAV_WORKER_THREADS``); returns what torch then
    uses. By default torch takes one per core, and the server's votes wait for a core."""
    import torch

    torch.set_num_threads(threads)
    return torch.get_num_threads()


def _lower_priority(niceness: int) -> None:
    """Take ``niceness`` (relative to the process's own): on a small machine rendering and
    training would otherwise share the cores evenly with the server, and a vote that arrives then
    waits for its time slice (issue 30, item 7)."""
    if niceness and hasattr(os, "nice"):
        try:
            os.nice(niceness)
        except OSError as exc:  # a container without the right: run at the same priority, say so
            log.warning("could not lower the worker's priority by %d: %s", niceness, exc)


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the server that started it dies, even by SIGKILL, so
    a worker is never left running beside the next server's (Linux; elsewhere a no-op)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


class WorkerKeeper:
    """``prefnav serve``'s worker: one ``prefnav worker`` child, started again if it dies, stopped
    with the server."""

    def __init__(self, env: dict | None = None):
        self.env = env
        self.proc: subprocess.Popen | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.starts = 0

    def argv(self) -> list[str]:
        return [sys.executable, "-m", "prefnav_cli", "worker"]

    def _spawn(self) -> subprocess.Popen:
        self.starts += 1
        return subprocess.Popen(self.argv(), env=self.env, preexec_fn=_die_with_parent if sys.platform == "linux" else None)

    def start(self) -> "WorkerKeeper":
        self.proc = self._spawn()
        self._thread = threading.Thread(target=self._watch, name="prefnav-worker-keeper", daemon=True)
        self._thread.start()
        return self

    def _watch(self) -> None:
        wait = RESTART_WAIT_S
        while not self._stop.is_set():
            started = time.monotonic()
            code = self.proc.wait()
            if self._stop.is_set():
                return
            wait = RESTART_WAIT_S if time.monotonic() - started > 60 else min(wait * 2, 60.0)
            print(f"prefnav serve: the worker exited with {code}; starting it again in {wait:g} s", file=sys.stderr,
                  flush=True)
            if self._stop.wait(wait):
                return
            self.proc = self._spawn()

    def stop(self, timeout_s: float = 15.0) -> None:
        self._stop.set()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
