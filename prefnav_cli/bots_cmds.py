"""``prefnav bots``: simulated participants that vote through the participants' HTTP API.

Each bot holds one participant token and a hidden utility of what it sees, computed from the
``GET /api/me/next`` payload only (the overlay series of SPEC §9: speed ``v``, ``omega``,
``t_social``, ``r_stop``), exactly what a person's browser gets; it never sees w. Judgements
are Bradley-Terry draws (:func:`preference.synthetic.choose`) at temperature ``--noise`` in
utility units (0: always the better side).

Utilities: the synthetic participants of the preference package
(:data:`experiments.oracle.PARTICIPANTS`: ``speedy``, ``cautious``, ``cafe``), applied to
:func:`experiments.oracle.series_features` of the overlay series, the same features the oracle
experiments' synthetic participants read from whole trajectories.

Tokens: the API shows participant tokens only once, in the answer to ``POST /api/studies``;
pass that JSON (or the dashboard's "Download links" file) with ``--links FILE``, or the tokens
with ``--tokens``. With ``--drive`` and the admin token the bots also start each iteration and
the validation, so a whole study runs unattended (dry runs, end-to-end tests).
"""
from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path
from typing import Callable, Optional

import typer

app = typer.Typer()

# The names of experiments.oracle.PARTICIPANTS, spelled out: importing that module pulls in torch
# (seconds), and `--help` or a mistyped option must answer at once. A test keeps the two equal.
UTILITIES = ("speedy", "cautious", "cafe")
#: Inattentive participants: they do not look at the pair (a coin, or always side A).
INATTENTIVE = ("random", "always-A")
KINDS = UTILITIES + INATTENTIVE
#: The demo study delivers drinks in the cafe, so its simulated participants care for that.
DEFAULT_UTILITY = "cafe"


def features(side: dict) -> dict[str, float]:
    """:func:`series_features` of one side of a ``/api/me/next`` pair (its overlay series)."""
    import numpy as np

    from experiments.oracle import series_features

    ov = side["overlay"]
    return series_features(ov["v"], ov["omega"], ov["t_social"], np.asarray(ov["r_stop"]) < 0)


def utility_of(side: dict, name: str) -> float:
    from experiments.oracle import SyntheticParticipant

    return SyntheticParticipant.named(name).utility_of_features(features(side))


def choose(pair: dict, name: str, noise: float, rng) -> str:
    """'A' or 'B' for a ``/api/me/next`` pair (Bradley-Terry at temperature ``noise``)."""
    if name == "random":
        return "A" if rng.random() < 0.5 else "B"
    if name == "always-A":
        return "A"
    from preference.synthetic import choose as bt_choose

    ua, ub = utility_of(pair["A"], name), utility_of(pair["B"], name)
    return "A" if bool(bt_choose(ua, ub, rng, temperature=noise)) else "B"


def parse_crowd(crowd: str, n_tokens: int) -> list[str]:
    """``"4:cafe,1:random"``: the kind of each token, in the order of the tokens."""
    kinds = []
    for part in crowd.split(","):
        count, _, kind = part.strip().partition(":")
        if not count.strip().isdigit() or kind.strip() not in KINDS:
            raise ValueError(f"each part is COUNT:KIND with KIND one of {', '.join(KINDS)}; got {part.strip()!r}")
        kinds += [kind.strip()] * int(count)
    if len(kinds) != n_tokens:
        raise ValueError(f"the crowd has {len(kinds)} bots, the tokens are {n_tokens}")
    return kinds


def read_tokens(links: Path | None, tokens: str | None, study: int | None) -> list[str]:
    """Tokens from ``--tokens`` or a links file (``POST /api/studies`` answer or the dashboard's download)."""
    if tokens:
        return [t.strip() for t in tokens.split(",") if t.strip()]
    if links is None:
        raise typer.BadParameter("give --links FILE (the JSON of the study's creation) or --tokens",
                                 param_hint="--links")
    data = json.loads(Path(links).read_text())
    sid = data.get("id", data.get("study"))
    if study is not None and sid is not None and int(sid) != study:
        raise typer.BadParameter(f"{links} holds the links of study {sid}, not {study}", param_hint="--links")
    out = [p["token"] for p in data.get("participants", []) if p.get("token")]
    if not out:
        raise typer.BadParameter(f"{links} has no participant tokens", param_hint="--links")
    return out


class BotsError(RuntimeError):
    """A run that cannot go on: the server unreachable or answering with an error."""


class BotsInputError(BotsError):
    """A token, study or URL given to the bots that the server refuses; ``option`` names it."""

    def __init__(self, message: str, option: str):
        super().__init__(message)
        self.option = option


def _detail(r) -> str:
    try:
        body = r.json()
    except ValueError:
        return r.text[:200]
    return str(body.get("detail", body)) if isinstance(body, dict) else str(body)[:200]


def _checked(r, what: str):
    """``r`` if it succeeded, else a :class:`BotsError` saying what was asked and the answer."""
    if r.is_success:
        return r
    raise BotsError(f"{what}: HTTP {r.status_code} {_detail(r)}")


def preflight(http, tokens: list[str], *, study: int | None, admin: dict, drive: bool) -> None:
    """Check the server, every token and (for ``--drive``) the study and admin token before any
    vote, so that a typo stops the run before some bots have voted and others not."""
    import httpx

    try:
        health = http.get("/api/health")
    except httpx.TransportError as exc:
        raise BotsInputError(f"cannot reach the server at {http.base_url} ({exc}); is `prefnav serve` running?",
                             "--url") from None
    if not health.is_success:
        raise BotsInputError(f"{http.base_url} is not a prefnav server (GET /api/health: HTTP {health.status_code})",
                             "--url")
    if drive:
        r = http.get(f"/api/studies/{study}", headers=admin)
        if r.status_code in (401, 403):
            raise BotsInputError(f"the admin token is refused: {_detail(r)}", "--admin-token")
        if r.status_code == 404:
            raise BotsInputError(f"no study {study} on {http.base_url}", "--study")
        _checked(r, f"GET /api/studies/{study}")
    for i, tok in enumerate(tokens, 1):
        # GET /api/me, not /api/me/next: a check must not mark anyone's pair as shown.
        r = http.get("/api/me", headers={"Authorization": f"Bearer {tok}"})
        if r.status_code in (401, 403):
            raise BotsInputError(f"participant token {i} of {len(tokens)} is refused: {_detail(r)}",
                                 "--tokens/--links")
        me = _checked(r, f"GET /api/me with token {i}").json()
        if study is not None and me["study_id"] != study:
            raise BotsInputError(f"participant token {i} of {len(tokens)} belongs to study {me['study_id']} "
                                 f"({me['study_name']!r}), not to --study {study}", "--tokens/--links")


def run_bots(url: str, tokens: list[str], utility: str, *, study: int | None = None, noise: float = 0.3,
             admin_token: str | None = None, drive: bool = False, until: str = "done", seed: int = 0,
             poll_s: float = 0.5, timeout_s: float = 3600.0, echo: Callable[[str], None] = print) -> dict:
    """Vote with every token until the study is done (or, ``until="round"``, no bot has a pair).

    Returns counts: ``votes``, ``A``, ``B`` and ``rounds`` (iterations/validation started).

    Raises:
        BotsInputError: before any vote, for an unreachable server, a refused token, a token of
            another study than ``study``, or (with ``drive``) an unknown study or refused admin token.
        BotsError: the server failed a request during the run (the message has its answer).
        TimeoutError: not finished within ``timeout_s``.
    """
    import httpx

    kinds = list(utility) if isinstance(utility, (list, tuple)) else [utility] * len(tokens)
    if any(k not in KINDS for k in kinds) or len(kinds) != len(tokens):
        raise ValueError(f"unknown utility in {utility!r}; one of {sorted(KINDS)}, one per token")
    if drive and (admin_token is None or study is None):
        raise ValueError("--drive needs --study and the admin token")
    stats = {"votes": 0, "A": 0, "B": 0, "rounds": 0}
    deadline = time.monotonic() + timeout_s
    admin = {"Authorization": f"Bearer {admin_token}"} if admin_token else {}
    with httpx.Client(base_url=url.rstrip("/"), timeout=30) as http:
        try:
            preflight(http, tokens, study=study, admin=admin, drive=drive)
        except httpx.TransportError as exc:
            raise BotsError(f"lost the server at {http.base_url} while checking the tokens ({exc})") from None
        try:
            _vote_until_done(http, tokens, kinds, stats, seed, study=study, noise=noise, admin=admin, drive=drive,
                             until=until, poll_s=poll_s, deadline=deadline, timeout_s=timeout_s, echo=echo)
        except httpx.TransportError as exc:
            raise BotsError(f"lost the server at {http.base_url} after {stats['votes']} votes ({exc})") from None
    return stats


def _pair_rng(seed: int, query_id: int):
    import numpy as np

    return np.random.default_rng([seed, query_id])


def _vote_until_done(http, tokens, kinds, stats, seed, *, study, noise, admin, drive, until, poll_s, deadline,
                     timeout_s, echo) -> None:
    """The bots' loop: each pass, every bot with a pair votes; with ``drive`` an idle pass moves
    the study on. Counts go into ``stats``."""
    while time.monotonic() < deadline:
        voted = 0
        done = 0
        for tok, kind in zip(tokens, kinds):
            auth = {"Authorization": f"Bearer {tok}"}
            body = _checked(http.get("/api/me/next", headers=auth), "GET /api/me/next").json()
            if body["status"] == "done":
                done += 1
                continue
            if body["status"] != "pair":
                continue
            # Each pair's judgement from its own stream (the seed and the query id): a dry run
            # driven a round at a time (--until round, once per round) got the same draws each
            # round from one stream started afresh, so a coin-flipping bot repeated its flips.
            choice = choose(body, kind, noise, _pair_rng(seed, body["query_id"]))
            r = http.post("/api/me/votes", headers=auth,
                          json={"query_id": body["query_id"], "choice": choice, "request_id": f"bot-{uuid.uuid4()}"})
            if r.status_code == 409:  # answered meanwhile (another tab, another bot run)
                continue
            _checked(r, f"POST /api/me/votes (query {body['query_id']})")
            voted += 1
            stats["votes"] += 1
            stats[choice] += 1
        if voted:
            echo(f"bots: {voted} votes ({stats['votes']} in all)")
            continue
        if done == len(tokens):
            break
        if drive:
            st = _checked(http.get(f"/api/studies/{study}", headers=admin), f"GET /api/studies/{study}").json()
            if st["job"] and st["job"]["status"] == "failed":
                # Not retried here: the cause is the experimenter's to fix first.
                reason = (st["job"]["error"] or "unknown error").splitlines()[0]  # then the traceback
                raise BotsError(f"study {study}: job failed: {reason}\n"
                                f"fix the cause, then retry it: POST /api/studies/{study}/retry, or the dashboard")
            if st["state"] == "done":
                break
            path = {"start_iteration": "iterations", "start_validation": "validation"}.get(st["next_action"])
            if path:
                r = http.post(f"/api/studies/{study}/{path}", headers=admin)
                if r.status_code != 409:  # 409: someone else moved it first
                    _checked(r, f"POST /api/studies/{study}/{path}")
                    stats["rounds"] += 1
                    echo(f"bots: started {'iteration ' + str(st['iteration'] + 1) if path == 'iterations' else 'the validation'}")
                continue
        elif until == "round":
            break
        time.sleep(poll_s)
    else:
        raise TimeoutError(f"bots: not finished after {timeout_s:.0f} s ({stats})")


@app.command("bots")
def bots(
    study: int = typer.Option(..., "--study", help="Study id."),
    utility: str = typer.Option(DEFAULT_UTILITY, "--utility",
                                help="Hidden utility: speedy, cautious or cafe; or an inattentive kind: random or always-A."),
    crowd: Optional[str] = typer.Option(None, "--crowd", help="A mixed crowd, e.g. 4:cafe,1:random: the kind of each "
                                                              "token in order (instead of --utility)."),
    noise: float = typer.Option(0.3, "--noise", min=0.0, help="Bradley-Terry temperature in utility units (0: noiseless)."),
    url: Optional[str] = typer.Option(None, "--url", help="Server URL (default PREFNAV_PUBLIC_URL or http://HOST:PORT)."),
    links: Optional[Path] = typer.Option(None, "--links", exists=True, dir_okay=False,
                                         help="JSON with the participants' tokens: the POST /api/studies answer or the dashboard's download."),
    tokens: Optional[str] = typer.Option(None, "--tokens", help="Comma-separated participant tokens (instead of --links)."),
    drive: bool = typer.Option(False, "--drive", help="Also start iterations and the validation (needs the admin token)."),
    admin_token: Optional[str] = typer.Option(None, "--admin-token", envvar="PREFNAV_ADMIN_TOKEN",
                                              help="Experimenter token, for --drive (default PREFNAV_ADMIN_TOKEN, "
                                                   "from the environment or .env as the server reads it)."),
    until: str = typer.Option("done", "--until", help="done: until the study is done; round: until no bot has a pair."),
    seed: int = typer.Option(0, "--seed", help="Seed of the judgement noise."),
    timeout: float = typer.Option(3600.0, "--timeout", help="Give up after this many seconds."),
):
    """Simulated participants: vote on every pair with a hidden utility, through the HTTP API."""
    if utility not in KINDS:
        raise typer.BadParameter(f"one of {', '.join(KINDS)}", param_hint="--utility")
    if until not in ("done", "round"):
        raise typer.BadParameter("done or round", param_hint="--until")
    if drive and not admin_token:
        from server.config import Settings

        admin_token = Settings().admin_token  # .env too, where `prefnav serve` found it
    if drive and not admin_token:
        raise typer.BadParameter("--drive needs the admin token (--admin-token or PREFNAV_ADMIN_TOKEN)",
                                 param_hint="--admin-token")
    if url is None:
        from server.config import Settings

        url = os.environ.get("PREFNAV_PUBLIC_URL") or Settings().base_url
    toks = read_tokens(links, tokens, study)
    kinds = utility
    if crowd is not None:
        try:
            kinds = parse_crowd(crowd, len(toks))
        except ValueError as exc:
            raise typer.BadParameter(str(exc), param_hint="--crowd") from None
    typer.echo(f"bots: {len(toks)} participants of study {study}, utility {utility}, noise {noise}, server {url}")
    try:
        stats = run_bots(url, toks, kinds, study=study, noise=noise, admin_token=admin_token, drive=drive,
                         until=until, seed=seed, timeout_s=timeout, echo=typer.echo)
    except BotsInputError as exc:
        raise typer.BadParameter(str(exc), param_hint=exc.option) from None
    except (BotsError, TimeoutError) as exc:
        typer.echo(f"prefnav bots: {exc}", err=True)
        raise typer.Exit(1) from None
    typer.echo(json.dumps({"study": study, "utility": utility, **stats}))
