"""`prefnav study create|status|retry` on a real database brought up by the real migrations,
with the worker run by hand in between (as a running server's would)."""
from __future__ import annotations

import shutil

import pytest
from typer.testing import CliRunner

from policies import DEFAULT_CHECKPOINT
from prefnav_cli.main import app
from server.db import Database
from server.render import Renderer
from server.worker import Worker
from tests.server.conftest import database_url_for


@pytest.fixture
def cli(tmp_path, monkeypatch):
    """Runs ``prefnav study ...`` against a fresh database of its own (no ``.env`` read)."""
    monkeypatch.chdir(tmp_path)
    url = database_url_for(tmp_path) or f"sqlite:///{tmp_path / 'prefnav.db'}"
    env = {"PREFNAV_DATABASE_URL": url, "PREFNAV_PUBLIC_URL": "http://study.example"}

    def run(*args: str):
        result = CliRunner().invoke(app, ["study", *args], env=env)
        return result.exit_code, " ".join(result.output.replace("│", " ").split())

    run.url = url
    return run


def test_bad_options_are_refused_by_name_and_create_nothing(cli):
    code, out = cli("create", "--name", "x", "--participants", "ann", "--controller", "moon")
    assert code == 2 and "--controller" in out, out
    code, out = cli("create", "--name", "x", "--participants", "ann,ann")
    assert code == 2 and "--participants" in out and "Value error" not in out, out
    assert "--participants: participant names must be unique" in out, out
    code, out = cli("create", "--name", "x", "--participants", "ann", "--pairs", "1")
    assert code == 2 and "--pairs" in out and "a round needs at least 2 pairs" in out, out
    assert cli("status") == (0, "no studies yet: prefnav study create, or the dashboard")
    code, out = cli("status", "7")
    assert code == 2 and "STUDY_ID" in out and "no study with id 7" in out, out
    code, out = cli("retry", "7")
    assert code == 2 and "STUDY_ID" in out and "no study with id 7" in out, out


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.is_file(), reason="the shipped policy checkpoint is missing")
def test_status_shows_a_failed_job_and_retry_runs_it_again(cli, tmp_path):
    code, out = cli("create", "--name", "cafe pilot", "--participants", "ann,bob", "--iterations", "1",
                    "--pairs", "1", "--steps", "20", "--agents", "2", "--controller", "policy")
    assert code == 0, out
    assert out.count("http://study.example/p/") == 2 and "study 1 'cafe pilot' created" in out
    assert cli("status") == (0, "study 1 'cafe pilot': draft, iteration 0 of 1, next: wait_for_render; "
                                "prepare job of iteration 1: pending")

    db = Database(cli.url)
    checkpoint = tmp_path / "copied-later.pt"
    worker = Worker(db, Renderer("policy", checkpoint), attempts=1)
    try:
        assert worker.run_one()  # fails: no checkpoint there
        code, out = cli("status", "1")
        assert code == 0
        assert "next: retry_job; prepare job of iteration 1: failed after 1 attempt" in out, out
        assert f"last error: PolicyLoadError: no policy checkpoint at {checkpoint}" in out
        assert "no round open for votes; participants: ann, bob" in out and out.endswith("fix the cause, then: prefnav study retry 1")

        shutil.copyfile(DEFAULT_CHECKPOINT, checkpoint)
        code, out = cli("retry", "1")
        assert code == 0 and "the prepare job of iteration 1 is queued again" in out, out
        code, out = cli("retry", "1")
        assert code == 1 and "nothing to retry: study 1 has no failed job (its latest, prepare, is pending)" in out, out
        assert worker.run_one()
    finally:
        db.dispose()
    code, out = cli("status")
    assert (code, out) == (0, "study 1 'cafe pilot': draft, iteration 0 of 1, next: start_iteration; "
                              "prepare job of iteration 1: done")
    from server import services as svc

    db = Database(cli.url)
    try:
        with db.session() as s:
            svc.start_iteration(s, 1)
    finally:
        db.dispose()
    code, out = cli("status", "1")
    assert code == 0 and "ann: 0 of 1 votes this round bob: 0 of 1 votes this round" in out, out


def test_create_writes_the_links_file_that_bots_read_and_never_overwrites_one(cli, tmp_path):
    import json
    import re
    import stat

    from prefnav_cli.bots_cmds import read_tokens

    links = tmp_path / "study-links.json"
    code, out = cli("create", "--name", "pilot", "--participants", "ann,bob", "--links", str(links))
    assert code == 0 and f"links written to {links}" in out, out
    printed = re.findall(r"http://study\.example/p/(\S+)", out)
    doc = json.loads(links.read_text())
    assert doc["id"] == 1 and doc["name"] == "pilot"
    assert [(p["name"], p["token"]) for p in doc["participants"]] == list(zip(["ann", "bob"], printed))
    assert doc["participants"][0]["url"] == f"http://study.example/p/{printed[0]}"
    assert stat.S_IMODE(links.stat().st_mode) == 0o600  # the tokens are the participants' passwords
    assert read_tokens(links, None, 1) == printed
    # refused before a study is made: an existing file may hold another study's only copy of its tokens
    for target, why in ((links, "exists"), (tmp_path / "nowhere" / "l.json", "no directory")):
        code, out = cli("create", "--name", "second", "--participants", "cy", "--links", str(target))
        assert code == 2 and "--links" in out and why in out, out
    assert json.loads(links.read_text()) == doc
    code, out = cli("status")
    assert code == 0 and "study 1 'pilot'" in out and "study 2" not in out, out


def test_create_takes_the_reliability_and_recruitment_settings(cli):
    import re

    from sqlalchemy import select

    from server import services as svc
    from server.models import Study

    code, out = cli("create", "--name", "careful", "--participants", "ann,bob,cy", "--allow-equal",
                    "--repeat-share", "0.2", "--shared-share", "0.1", "--attention-rate", "0.25",
                    "--attention-fail-share", "0.5", "--recruitment", "--completion-redirect", "https://panel.example/done")
    assert code == 0, out
    join = re.search(r"recruitment link \(shown only now; add \?pid=<external id>\): http://study\.example/join/(\S+)", out)
    assert join, out
    db = Database(cli.url)
    try:
        with db.session() as s:
            study = s.scalars(select(Study)).one()
            assert {k: study.settings[k] for k in ("allow_equal", "repeat_share", "shared_share", "attention_rate",
                                                    "attention_fail_share", "recruitment", "completion_redirect")} == {
                "allow_equal": True, "repeat_share": 0.2, "shared_share": 0.1, "attention_rate": 0.25,
                "attention_fail_share": 0.5, "recruitment": True, "completion_redirect": "https://panel.example/done"}
            # the printed link is the study's: it hands out a slot
            assert svc.join(s, join.group(1), "ext-1")
    finally:
        db.dispose()
    # each refused by its own option's name, and nothing created
    for args, option in ((["--repeat-share", "0.9"], "--repeat-share"),
                         (["--completion-redirect", "https://panel.example/done"], "--completion-redirect"),
                         (["--recruitment", "--completion-redirect", "javascript:alert(1)"], "--completion-redirect")):
        code, out = cli("create", "--name", "bad", "--participants", "dee", *args)
        assert code == 2 and option in out, (args, out)
    code, out = cli("status")
    assert "study 2" not in out, out
