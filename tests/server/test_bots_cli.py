"""`prefnav bots` refuses what the server refuses before any bot votes: a bad participant token
among good ones, a token of another study, an unreachable server, an unknown study or a wrong
admin token for --drive, each with a message naming the option (exit code 2), not a traceback,
and with no pair marked shown; and a full round still runs."""
from __future__ import annotations

import json

import httpx
from typer.testing import CliRunner

from prefnav_cli import bots_cmds
from tests.server.conftest import ADMIN, create_study, free_port, wait_for


def _bots(*args: str):
    return CliRunner().invoke(bots_cmds.app, ["--utility", "cafe", "--timeout", "120", *args])


def _text(result) -> str:
    """The output with typer's error box and line wrapping taken out."""
    return " ".join(result.output.replace("│", " ").split())


def assert_nothing_shown(url: str, sid: int, admin: dict) -> None:
    """Checking the tokens showed nobody a pair: the experimenter's "first shown" times stay empty."""
    shown = httpx.get(f"{url}/api/studies/{sid}/iterations/1", headers=admin, timeout=30).json()["queries"]
    assert shown and all(q["shown_at"] is None for q in shown), shown


def _votes(url: str, sid: int) -> list:
    return httpx.get(f"{url}/api/studies/{sid}/export", headers={"Authorization": f"Bearer {ADMIN}"},
                     timeout=30).json()["votes"]


def test_bad_input_is_refused_before_any_vote_and_a_good_round_runs(server, admin):
    url = server.url
    created = create_study(url, ["p1", "p2"], iterations=1)
    sid = created["id"]
    tokens = ",".join(p["token"] for p in created["participants"])
    wait_for(url, sid, lambda s: s["prepared"] >= 1)
    assert httpx.post(f"{url}/api/studies/{sid}/iterations", headers=admin).status_code == 200

    bad_token = _bots("--study", str(sid), "--url", url, "--tokens", tokens + ",not-a-token")
    assert bad_token.exit_code == 2, bad_token.output
    assert "--tokens/--links" in bad_token.output and "token 3 of 3 is refused" in bad_token.output
    assert "Traceback" not in bad_token.output
    assert _votes(url, sid) == []  # the two good bots did not vote before the third was refused
    assert_nothing_shown(url, sid, admin)

    other = create_study(url, ["q1"], iterations=1)
    foreign = _bots("--study", str(sid), "--url", url, "--tokens", tokens + "," + other["participants"][0]["token"])
    assert foreign.exit_code == 2, foreign.output
    assert "--tokens/--links" in _text(foreign)
    assert f"token 3 of 3 belongs to study {other['id']} ('test study'), not to --study {sid}" in _text(foreign)

    nowhere = _bots("--study", str(sid), "--url", f"http://127.0.0.1:{free_port()}", "--tokens", tokens)
    assert nowhere.exit_code == 2 and "--url" in nowhere.output and "cannot reach the server" in nowhere.output

    no_study = _bots("--study", "999", "--url", url, "--tokens", tokens, "--drive", "--admin-token", ADMIN)
    assert no_study.exit_code == 2 and "--study" in no_study.output and "no study 999" in no_study.output

    wrong_admin = _bots("--study", str(sid), "--url", url, "--tokens", tokens, "--drive", "--admin-token", "nope")
    assert wrong_admin.exit_code == 2 and "--admin-token" in wrong_admin.output
    assert _votes(url, sid) == []
    assert_nothing_shown(url, sid, admin)

    ok = _bots("--study", str(sid), "--url", url, "--tokens", tokens, "--until", "round")
    assert ok.exit_code == 0, ok.output
    stats = json.loads(ok.output.strip().splitlines()[-1])
    per = httpx.get(f"{url}/api/studies/{sid}", headers=admin, timeout=30).json()["settings"]["pairs_per_participant"]
    assert stats["votes"] == 2 * per == len(_votes(url, sid))


def test_a_round_at_a_time_does_not_repeat_the_same_draws(server, admin):
    """Driven one round at a time (`--until round`, once per round, the same --seed), a coin-
    flipping bot's answers differ between rounds: each pair's judgement has its own stream (seed,
    query id). One stream started afresh per run gave round 2 exactly round 1's flips."""
    url = server.url
    created = create_study(url, ["p1"], iterations=2, pairs_per_participant=10, auto_advance=True)
    sid, tok = created["id"], created["participants"][0]["token"]
    rounds = []
    for k in (1, 2):
        wait_for(url, sid, lambda s, k=k: s["state"] == "collecting" and s["iteration"] == k)
        run = CliRunner().invoke(bots_cmds.app, ["--utility", "random", "--timeout", "120", "--study", str(sid),
                                                 "--url", url, "--tokens", tok, "--until", "round"])
        assert run.exit_code == 0, run.output
        qs = httpx.get(f"{url}/api/studies/{sid}/iterations/{k}", headers=admin, timeout=30).json()["queries"]
        rounds.append([q["choice"] for q in sorted(qs, key=lambda q: q["query_id"])])
    assert all(len(r) == 10 and set(r) <= {"A", "B"} for r in rounds), rounds
    assert rounds[0] != rounds[1], rounds
