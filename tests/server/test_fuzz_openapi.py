"""schemathesis with every check over every operation of the OpenAPI schema (issue 30, item 6):
0 failures. Before, the same run (``st run URL --checks all``, seed 1, 30 examples) found 31
unique failures: 28 undocumented statuses (401, 404, 409 on most routes), 2 schema-valid bodies
refused (``participants: [""]``, a ``reason`` with a control character) and the ``text/csv``
export undocumented; with those documented, the run found four more: ``Allow: POST`` only for
``OPTIONS /api/studies``, FastAPI's undocumented 400 for a body that is not UTF-8, a 422 for
``"equal"`` in a study without allow_equal, and ``"recruitment": 0`` taken as false.

The ``schemathesis`` command runs as the issue's tester ran it, all four phases (examples,
coverage, fuzzing, stateful) and ``--checks all``: no server error, every status and content
type documented, every answer and header as its schema says, schema-invalid requests refused,
schema-valid ones accepted (or refused only for the state of the study: 404, 409), 405 with a
right ``Allow``, and the token enforced on every route that declares it (``ignored_auth``). Its
hooks (``schemathesis_hooks.py``) give each route its token and leave out the one kind of
schema-valid study JSON Schema cannot tell from a refused one (``test_the_sample_rule_...``).
Half the ids it draws are those of a study with an open round, so routes answer 200 and 409 as
well as 404. ``object_level_authorization`` runs but has nothing to compare: no route lets one
participant read an object by its id (test_authorisation.py tries every route with every token)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import ADMIN, ServerProcess, bearer, database_url_for
from tests.server.inproc import app_client
from tests.server.schemathesis_hooks import breaks_sample_rule

ROOT = Path(__file__).resolve().parents[2]
#: Test cases per operation and phase: enough to reach every status of every route (their
#: failures before appeared at 30), small enough for about a minute on a quiet 2-core machine.
MAX_EXAMPLES = 25
SEED = 1


#: The study the fuzzed requests find (besides those they create): its first round rendered and open.
STUDY = {"name": "fuzzed", "participants": ["ann", "bob"], "agents": 1, "steps": 10, "iterations": 1,
         "pairs_per_participant": 2, "controller": "scripted", "optimizer": {"n_update": 20, "n_sample": 50, "n_forward": 4}}


def open_round(data_dir: Path) -> dict:
    """A study with an open round, made in process in the database the server will open: the
    server itself runs no worker, or the studies the fuzzer creates would be rendered at any size."""
    with app_client(data_dir, database_url=database_url_for(data_dir)) as c:
        created = c.post("/api/studies", json=STUDY, headers=bearer(ADMIN)).json()
        assert Worker(c.app.state.db, Renderer("scripted")).run_one()
        sid = created["id"]
        c.post(f"/api/studies/{sid}/iterations", headers=bearer(ADMIN)).raise_for_status()
        queries = c.get(f"/api/studies/{sid}/iterations/1", headers=bearer(ADMIN)).json()["queries"]
    return {"study": sid, "token": created["participants"][0]["token"], "participants": STUDY["participants"],
            "queries": [q["query_id"] for q in queries if q["participant"] == "ann"],
            "trajectories": sorted({t for q in queries for t in (q["trajectory_A"], q["trajectory_B"])})}


#: Half the generated ids (and names) are those of the open study, so that every route also
#: answers for things that exist, not only 404 (schemathesis' dictionaries).
CONFIG = """
[dictionaries]
studies = {{ values = [{study}] }}
rounds = {{ values = [1] }}
trajectories = {{ values = {trajectories} }}
queries = {{ values = {queries} }}
names = {{ values = {participants} }}

[parameters]
"path.study_id" = {{ dictionary = "studies", probability = 0.5 }}
"path.k" = {{ dictionary = "rounds", probability = 0.5 }}
"path.traj_id" = {{ dictionary = "trajectories", probability = 0.5 }}
"body.query_id" = {{ dictionary = "queries", probability = 0.5 }}
"body.participant" = {{ dictionary = "names", probability = 0.5 }}
"""


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("fuzz")
    known = open_round(data_dir)
    s = ServerProcess(data_dir, {"PREFNAV_RUN_WORKER": "false", "PREFNAV_VISER_ENABLED": "false"}).start()
    s.known = known
    yield s
    s.stop()


def test_schemathesis_with_every_check_finds_nothing(srv, tmp_path):
    env = {**os.environ, "SCHEMATHESIS_HOOKS": "tests.server.schemathesis_hooks",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "PREFNAV_FUZZ_ADMIN": ADMIN, "PREFNAV_FUZZ_PARTICIPANT": srv.known["token"]}
    config = tmp_path / "schemathesis.toml"
    config.write_text(CONFIG.format(**{k: json.dumps(v) for k, v in srv.known.items()}))
    # In tmp_path: schemathesis keeps its cache of failures (.schemathesis/) in the working folder.
    run = subprocess.run(
        [sys.executable, "-c", "from schemathesis.cli import schemathesis; schemathesis()",
         "--config-file", str(config), "run", srv.url + "/openapi.json", "--checks", "all",
         "--phases", "examples,coverage,fuzzing,stateful", "--max-examples", str(MAX_EXAMPLES), "--seed", str(SEED),
         "--workers", "1",
         "--suppress-health-check", "all", "--request-timeout", "30"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    out = run.stdout + run.stderr
    summary = out[out.rfind("SUMMARY"):] if "SUMMARY" in out else out[-3000:]
    assert run.returncode == 0, out[-12000:]
    assert "Tested: 17" in summary, summary  # every operation


def test_the_sample_rule_the_hooks_leave_out_is_a_422_naming_the_optimizer(srv):
    """n_sample >= participants x pairs_per_participant is arithmetic between fields, which JSON
    Schema cannot state: the fuzz run leaves such bodies out of its valid ones, and this is what
    the server answers them."""
    body = {"name": "few", "participants": ["a", "b"], "pairs_per_participant": 3, "optimizer": {"n_sample": 5}}
    assert breaks_sample_rule(body)
    assert not breaks_sample_rule({**body, "optimizer": {"n_sample": 6}})
    assert breaks_sample_rule({"name": "x", "participants": ["a", "b"], "optimizer": {"n_sample": 3}})  # default 2 pairs
    r = httpx.post(srv.url + "/api/studies", json=body, headers={"Authorization": f"Bearer {ADMIN}"})
    assert r.status_code == 422, r.text
    err = r.json()
    assert err["errors"][0]["loc"] == ["body", "optimizer"] and "n_sample (5) must be >= n_query (6)" in err["detail"], err


def test_schema_lists_every_route(srv):
    paths = set(httpx.get(srv.url + "/openapi.json").json()["paths"])
    assert {"/api/health", "/api/studies", "/api/studies/{study_id}", "/api/me/next", "/api/me/votes",
            "/api/studies/{study_id}/export", "/api/trajectories/{traj_id}"} <= paths
