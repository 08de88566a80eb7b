"""The commands ``prefnav serve --demo`` prints run as printed (issue 33: its bots line exited 2,
"Missing option '--utility'"). A real demo server, the lines parsed from what it printed, each run
in a shell-free subprocess with the set-up clone's ``prefnav`` on PATH."""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.server.conftest import POSTGRES_URL
from tests.server.test_demo import DemoServer

BACKTICKED = re.compile(r"`(prefnav bots [^`]+)`")
UNATTENDED = re.compile(r"validation included: (.+)$", re.M)


def _env() -> dict:
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}


@pytest.mark.skipif(bool(POSTGRES_URL), reason="the demo runs on the embedded SQLite default")
def test_the_bots_lines_serve_demo_prints_finish_the_study(tmp_path):
    # One round of one pair and one validation judgement each: the lines are what is tested, not the study.
    server = DemoServer(tmp_path)
    server.env.update({"PREFNAV_STUDY_ITERATIONS": "1", "PREFNAV_STUDY_PAIRS_PER_PARTICIPANT": "1",
                       "PREFNAV_STUDY_VALIDATION_PER_PARTICIPANT": "1"})
    server.start()
    procs = []
    try:
        out = server.output
        plain, unattended = BACKTICKED.search(out), UNATTENDED.search(out)
        assert plain and unattended, out
        unattended_line = unattended.group(1).strip()
        assert "--admin-token" in unattended_line, unattended_line  # the generated one: nothing else holds it
        # The first, run as a participant's stand-in would: it votes every round (they open by
        # themselves); the second also starts the validation. Both end when the study is done.
        for line in (plain.group(1), unattended_line):
            procs.append(subprocess.Popen(shlex.split(line), env={**_env(), "PREFNAV_PORT": str(server.port)},
                                          cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
            time.sleep(1)
        outputs = []
        for p in procs:
            try:
                outputs.append(p.communicate(timeout=600)[0])
            except subprocess.TimeoutExpired:
                p.kill()
                outputs.append(p.communicate()[0])
        assert [p.returncode for p in procs] == [0, 0], outputs
        assert "Missing option" not in "".join(outputs)
        token = shlex.split(unattended_line)[shlex.split(unattended_line).index("--admin-token") + 1]
        st = httpx.get(f"{server.url}/api/studies/1", headers={"Authorization": f"Bearer {token}"}, timeout=30).json()
        assert st["state"] == "done", st
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
        server.stop()
