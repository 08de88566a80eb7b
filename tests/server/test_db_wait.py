"""The server waits for its database at start instead of crashing on the first refused connection."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

import pytest

from server.migrate import DatabaseUnreachable, wait_for_database



def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_waits_until_the_database_can_be_opened(tmp_path):
    # SQLite refuses to open a file in a missing folder (OperationalError), as PostgreSQL
    # refuses connections while it initialises; the folder appears 0.6 s later.
    folder = tmp_path / "later"
    url = f"sqlite:///{folder / 'prefnav.db'}"
    timer = threading.Timer(0.6, folder.mkdir)
    timer.start()
    try:
        failures = wait_for_database(url, timeout_s=10, poll_s=0.1)
    finally:
        timer.cancel()
    assert failures >= 3  # it did have to wait
    assert (folder / "prefnav.db").exists()


def test_a_database_that_never_answers_gives_a_clear_error_without_the_password():
    url = f"postgresql+psycopg://prefnav:s3cret-pw@127.0.0.1:{free_port()}/prefnav"
    start = time.monotonic()
    with pytest.raises(DatabaseUnreachable) as err:
        wait_for_database(url, timeout_s=1.0, poll_s=0.2)
    assert time.monotonic() - start < 5
    msg = str(err.value)
    assert "did not accept a connection within 1 s" in msg and "PREFNAV_DATABASE_URL" in msg
    assert "s3cret-pw" not in msg and "127.0.0.1" in msg


def test_serve_exits_with_the_message_when_the_database_stays_away(tmp_path):
    env = {**os.environ, "PREFNAV_DATA_DIR": str(tmp_path), "PREFNAV_DB_WAIT_S": "1",
           "PREFNAV_DATABASE_URL": f"postgresql+psycopg://prefnav:pw@127.0.0.1:{free_port()}/prefnav",
           "PREFNAV_PORT": str(free_port()), "PREFNAV_VISER_ENABLED": "false", "PREFNAV_RUN_WORKER": "false"}
    proc = subprocess.run([sys.executable, "-m", "prefnav_cli.main", "serve"], env=env, cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "prefnav serve: database" in proc.stderr and "PREFNAV_DB_WAIT_S" in proc.stderr
    assert "Traceback" not in proc.stderr
