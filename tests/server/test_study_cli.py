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


def _wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The 95% Wilson score interval of k of n, written out (no continuity correction)."""
    p, zz = k / n, z * z
    centre = (p + zz / (2 * n)) / (1 + zz / n)
    half = z / (1 + zz / n) * (p * (1 - p) / n + zz / (4 * n * n)) ** 0.5
    return centre - half, centre + half


def _k_of_n_words(k: int, n: int, ties: int, total: int) -> str:
    lo, hi = _wilson(k, n)
    return (f"w_best preferred in {k} of {n} ({k / n:.0%}, 95% CI {lo:.0%}-{hi:.0%}); "
            f"{ties} about equal; {total} pairs")


def test_status_prints_the_validation_with_and_without_the_excluded_participant(cli):
    """Issue 31: ``study status ID`` gives w_best's validation over everyone and, once someone is
    excluded, over the included participants only; both checked against the stored votes."""
    from sqlalchemy import select

    from server import services as svc
    from server.models import Participant, Query

    assert cli("status")[0] == 0  # migrates the fresh database
    db = Database(cli.url)
    # What each participant answers on their validation pairs, in order: w_best (w1), the random
    # w (w2), or about equal. cy mostly votes against w_best, so the two figures differ.
    plan = {"ann": ["w1", "w1", "w1", "w1"], "bob": ["w1", "w2", "equal", "w1"], "cy": ["w2", "w2", "w2", "w1"]}

    def answer(tokens, pick):
        for name, tok in tokens:
            answered = 0
            while True:
                with db.session() as s:
                    p = svc.participant_by_token(s, tok)
                    nxt = svc.next_for(s, p)
                    if nxt["status"] != "pair":
                        break
                    q = nxt["query"]
                    qid, choice = q.id, pick(name, answered, q)
                    svc.mark_shown(s, qid)
                with db.session() as s:
                    svc.cast_vote(s, svc.participant_by_token(s, tok), qid, choice, f"r{qid}")
                answered += 1

    def side(q, what: str) -> str:  # the side that shows w1 or w2
        return "equal" if what == "equal" else ("A" if q.first_is_a == (what == "w1") else "B")

    try:
        with db.session() as s:
            study, tokens = svc.create_study(
                s, "validated", list(plan), agents=2, steps=10, iterations=1, pairs_per_participant=1,
                validation_per_participant=4, controller="scripted", allow_equal=True,
                optimizer={"n_update": 20, "n_sample": 50, "n_forward": 4})
            sid = study.id
        worker = Worker(db, Renderer("scripted"), attempts=1)
        assert worker.run_one()  # renders iteration 1
        with db.session() as s:
            svc.start_iteration(s, sid)
        answer(tokens, lambda name, i, q: "A")
        assert worker.run_one()  # trains: w_best
        with db.session() as s:
            svc.start_validation(s, sid)
        assert worker.run_one()  # renders the validation pairs
        answer(tokens, lambda name, i, q: side(q, plan[name][i]))

        # The figures from the stored votes: in a validation query w1 is w_best, so a decisive
        # vote is a win when the side it chose showed w1.
        with db.read_session() as r:
            names = {p.id: p.name for p in r.scalars(select(Participant).where(Participant.study_id == sid))}
            qs = r.scalars(select(Query).where(Query.study_id == sid, Query.kind == "validation")).all()
            votes = [(names[q.participant_id], q.vote.choice, q.first_is_a) for q in qs]
            assert svc.get_study(r, sid).state == "done"
    finally:
        db.dispose()
    assert len(votes) == 12 and all(c is not None for _, c, _ in votes)

    def figures(who):
        mine = [(c, a) for n, c, a in votes if n in who]
        decisive = [(c, a) for c, a in mine if c != "equal"]
        return (sum((c == "A") == a for c, a in decisive), len(decisive), len(mine) - len(decisive), len(mine))

    everyone, careful = figures({"ann", "bob", "cy"}), figures({"ann", "bob"})
    assert everyone == (7, 11, 1, 12) and careful == (6, 7, 1, 8)  # as planned, whatever the sides
    line = f"validation: {_k_of_n_words(*everyone)}"

    code, out = cli("status", str(sid))
    assert code == 0 and "'validated': done, iteration 1 of 1, next: none" in out, out
    assert out.count(line) == 1, out
    assert "validation without" not in out, "nobody excluded: one validation figure"

    code, out = cli("exclude", str(sid), "cy", "--reason", "voted against the clean run")
    assert code == 0, out
    code, out = cli("status", str(sid))
    assert code == 0 and out.count(line) == 1, out
    assert out.count("validation without") == 1, out
    assert f"validation without cy (excluded): {_k_of_n_words(*careful)}" in out, out
    assert "cy: " in out and "EXCLUDED from training" in out

    # included again: the latest change counts, and the second line goes
    assert cli("include", str(sid), "cy")[0] == 0
    code, out = cli("status", str(sid))
    assert code == 0 and out.count(line) == 1 and "validation without" not in out, out
