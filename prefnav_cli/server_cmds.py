"""``prefnav serve`` and ``prefnav study create|status|retry``."""
from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer()


def _settings(**overrides):
    from server.config import Settings, SettingsError, StudyDefaults, load

    try:
        load(StudyDefaults)  # what every new study starts from
        return load(Settings, **{k: v for k, v in overrides.items() if v is not None})
    except SettingsError as exc:
        typer.echo(f"prefnav: {exc}", err=True)
        raise typer.Exit(2) from None


@app.command()
def serve(
    host: Optional[str] = typer.Option(None, "--host", help="API host (PREFNAV_HOST, default 127.0.0.1)."),
    port: Optional[int] = typer.Option(None, "--port", min=1, max=65535, help="API port (PREFNAV_PORT, default 8000)."),
    demo: bool = typer.Option(False, "--demo", help="Create a demo study (5 participants, rounds open by themselves) if there is none."),
):
    """Run the study server: migrations, REST API, background worker."""
    import uvicorn
    from sqlalchemy import select

    from server.app import create_app
    from server.models import Study
    from server.config import SettingsError
    from server.migrate import DatabaseUnreachable
    from server.services import create_study

    settings = _settings(host=host, port=port)
    taken = _port_taken(settings.host, settings.port)
    if taken:
        # Before migrations and the viewer: uvicorn would find out only after both had started.
        typer.echo(f"prefnav serve: cannot listen on {settings.host}:{settings.port} ({taken[0]}); "
                   f"choose another with {taken[1]}", err=True)
        raise typer.Exit(2)
    # The worker renders and trains; as a thread it would hold the interpreter that votes wait on.
    worker_process = settings.run_worker and settings.worker_mode == "process"
    try:
        app_ = create_app(settings, start_worker=settings.run_worker and not worker_process)
    except (DatabaseUnreachable, SettingsError) as exc:
        typer.echo(f"prefnav serve: {exc}", err=True)
        raise typer.Exit(2 if isinstance(exc, SettingsError) else 1) from None
    if demo:
        with app_.state.db.session() as s:
            if s.scalars(select(Study)).first() is None:
                # auto_advance: a newcomer who opens a link sees pairs without first finding the
                # dashboard's "Start iteration" (a real study leaves that to the experimenter).
                study, tokens = create_study(s, "demo: cafe drink delivery", ["alice", "bob", "carol", "dave", "erin"],
                                             auto_advance=True)
                typer.echo(f"demo study {study.id} created (each round opens by itself once rendered); participant links:")
                for name, tok in tokens:
                    typer.echo(f"  {name:>6}: {settings.base_url}/p/{tok}")
                demo_links = settings.data_dir / "demo-links.json"  # an earlier demo's is replaced: its study is gone
                try:
                    _write_links(demo_links, study, tokens, settings.base_url, replace=True)
                    typer.echo(f"  (also in {demo_links}, for `prefnav bots --study {study.id} --links {demo_links}`)")
                    typer.echo("  simulated participants for the whole study, validation included: "
                               + _demo_bots_line(study.id, demo_links, settings, app_.state.admin_token_generated))
                except OSError as exc:
                    typer.echo(f"prefnav serve: could not write {demo_links} ({exc.strerror})", err=True)
    typer.echo(f"prefnav: experimenter dashboard on {settings.base_url}/dashboard (log in with the admin token)")
    source = "PREFNAV_ADMIN_TOKEN" if settings.admin_token else (
        "printed above (first start)" if app_.state.admin_token_generated else "generated at first start (only its hash is stored; set PREFNAV_ADMIN_TOKEN to replace it)")
    typer.echo(f"prefnav: API on {settings.base_url}/api (docs {settings.base_url}/docs); admin token: {source}; "
               f"database {_safe_url(settings.url)}")
    from server.limits import uvicorn_options
    from server.worker_process import WorkerKeeper

    # Started after create_app has migrated the database, which the worker waits for.
    keeper = WorkerKeeper().start() if worker_process else None
    if keeper is not None:
        typer.echo(f"prefnav: background worker in its own process (pid {keeper.proc.pid}; PREFNAV_WORKER_MODE=thread "
                   "runs it inside the server)")
    try:
        # The request timeout, keep-alive, header limit and connection cap (docs/operations.md, Limits).
        uvicorn.run(app_, host=settings.host, port=settings.port, log_level="info", **uvicorn_options(settings))
    finally:
        if keeper is not None:
            keeper.stop()


@app.command()
def worker():
    """Run the background worker alone: render each iteration's pairs, retrain the utility net,
    render the validation, for the database of PREFNAV_DATABASE_URL (or PREFNAV_DATA_DIR's SQLite
    file). `prefnav serve` starts one beside itself; run this one where the server runs with
    PREFNAV_RUN_WORKER=false (a second machine, a compose service). It waits for the server to
    migrate the database; one worker per database."""
    import signal
    import sys

    from server.migrate import DatabaseUnreachable
    from server.worker_process import run

    settings = _settings()
    # SIGTERM (docker stop, `prefnav serve` stopping) ends it like Ctrl-C: the job it was running
    # is left marked running and the next start queues it again.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        run(settings)
    except DatabaseUnreachable as exc:
        typer.echo(f"prefnav worker: {exc}", err=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        pass


def _demo_bots_line(study_id: int, links: Path, settings, fresh_token: str | None) -> str:
    """A ``prefnav bots`` line that runs as printed and finishes the demo unattended: its rounds
    open by themselves, but the validation waits for the experimenter (the dashboard's "Start
    validation"), so these bots start it (``--drive``) with an admin token they can find."""
    import shlex
    import sys

    # The program as it was called (.venv/bin/prefnav from a set-up clone), else the installed name.
    prog = sys.argv[0] if Path(sys.argv[0]).name == "prefnav" else "prefnav"
    words = [prog, "bots", "--study", str(study_id), "--links", str(links), "--drive"]
    if fresh_token:
        words += ["--admin-token", fresh_token]  # printed just above anyway, and nowhere else to read
    elif not settings.admin_token:  # generated at an earlier start: only its hash is left
        return shlex.join(words) + " --admin-token TOKEN (the admin token of the first start)"
    # else PREFNAV_ADMIN_TOKEN, from the environment or .env, which `prefnav bots --drive` reads as well
    return shlex.join(words)


def _port_taken(host: str, port: int) -> tuple[str, str] | None:
    """``(why, option)`` if ``host:port`` cannot be listened on, else None: every address the host
    resolves to is tried as uvicorn's server binds it (SO_REUSEADDR, IPv6 sockets IPv6-only)."""
    import socket

    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        return f"host {host!r}: {exc.strerror}", "--host or PREFNAV_HOST"
    for family, kind, proto, _, addr in infos:
        try:
            sock = socket.socket(family, kind, proto)
        except OSError:  # an address family this kernel lacks (IPv6 off): skipped, as asyncio does
            continue
        with sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # a port in TIME_WAIT is free
            if family == socket.AF_INET6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                sock.bind(addr)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    return "the port is in use", "--port or PREFNAV_PORT"
                return exc.strerror or str(exc), "--host/--port or PREFNAV_HOST/PREFNAV_PORT"
    return None


study_app = typer.Typer(help="Create and inspect studies (same service code as the REST API).")


@study_app.command("create")
def study_create(
    name: str = typer.Option(..., "--name", help="Study name."),
    participants: str = typer.Option(..., "--participants", help="Comma-separated participant names."),
    iterations: Optional[int] = typer.Option(None, "--iterations", min=1, max=50),
    pairs: Optional[int] = typer.Option(None, "--pairs", min=1, max=20, help="Pairs per participant per iteration."),
    steps: Optional[int] = typer.Option(None, "--steps", min=10, max=2000),
    agents: Optional[int] = typer.Option(None, "--agents", min=1, max=20),
    validation: Optional[int] = typer.Option(None, "--validation", min=0, max=50, help="Validation judgements per participant."),
    seed: Optional[int] = typer.Option(None, "--seed", min=0),
    controller: Optional[str] = typer.Option(None, "--controller", help="policy or scripted."),
    allow_equal: bool = typer.Option(False, "--allow-equal", help='A third answer, "about equal" (default: forced choice, as in the paper).'),
    repeat_share: Optional[float] = typer.Option(None, "--repeat-share", min=0.0, max=0.5, help="Share of earlier pairs shown again with the sides swapped (self-consistency)."),
    shared_share: Optional[float] = typer.Option(None, "--shared-share", min=0.0, max=0.5, help="Pairs other participants answered, as a share of one's own (agreement between participants)."),
    attention_rate: Optional[float] = typer.Option(None, "--attention-rate", min=0.0, max=0.5, help="Share of pairs that are attention checks."),
    attention_fail_share: Optional[float] = typer.Option(None, "--attention-fail-share", min=0.0, max=1.0, help="Flag a participant who failed more than this share of their attention checks (default 0.25)."),
    recruitment: bool = typer.Option(False, "--recruitment", help="Open the study through one public link (printed once) that hands each external id (?pid=) a free slot."),
    completion_redirect: Optional[str] = typer.Option(None, "--completion-redirect", help="With --recruitment: the http(s) address participants are sent back to at the end."),
    links: Optional[Path] = typer.Option(
        None, "--links", dir_okay=False,
        help="Also write the links to this new JSON file (as POST /api/studies answers; `prefnav bots --links` reads it)."),
):
    """Create a study; prints each participant's link (tokens are shown only now)."""
    from pydantic import ValidationError

    from server.errors import ServiceError
    from server.schemas import StudyCreate
    from server.services import create_study, open_recruitment

    settings = _settings()
    if links is not None:  # checked first: the tokens exist only now, a file that cannot take them loses them
        if links.exists():
            raise typer.BadParameter(f"{links} exists (it may hold another study's tokens); give a new file",
                                     param_hint="--links")
        if not links.parent.is_dir():
            raise typer.BadParameter(f"no directory {links.parent}", param_hint="--links")
    names = [p.strip() for p in participants.split(",")]
    try:
        body = StudyCreate(name=name, participants=names, iterations=iterations, pairs_per_participant=pairs,
                           steps=steps, agents=agents, validation_per_participant=validation, seed=seed,
                           controller=controller, allow_equal=allow_equal or None, repeat_share=repeat_share,
                           shared_share=shared_share, attention_rate=attention_rate,
                           attention_fail_share=attention_fail_share, recruitment=recruitment or None,
                           completion_redirect=completion_redirect)
    except ValidationError as exc:
        err = exc.errors()[0]
        raise typer.BadParameter(err["msg"].removeprefix("Value error, "), param_hint="--" + str(err["loc"][0]).replace("_", "-")) from None
    if completion_redirect is not None and not recruitment:
        raise typer.BadParameter("only a study with --recruitment sends participants back", param_hint="--completion-redirect")
    db = _study_db(settings)
    join_token = None
    try:
        with db.session() as s:
            study, tokens = create_study(s, body.name, body.participants,
                                         **body.model_dump(exclude={"name", "participants", "recruitment"}, exclude_none=True))
            if recruitment:
                join_token = open_recruitment(s, study)
    except ServiceError as exc:
        option = {"pairs_per_participant": "--pairs", "participants": "--participants"}.get(exc.extra.get("field"))
        raise typer.BadParameter(exc.message, param_hint=option) from None
    finally:
        db.dispose()
    typer.echo(f"study {study.id} '{study.name}' created (iteration 1 renders when the server runs)")
    for n, t in tokens:
        typer.echo(f"  {n}: {settings.base_url}/p/{t}")
    if join_token is not None:
        typer.echo(f"recruitment link (shown only now; add ?pid=<external id>): {settings.base_url}/join/{join_token}")
    if links is not None:
        try:
            _write_links(links, study, tokens, settings.base_url, replace=False)
        except OSError as exc:  # the study exists: its links are printed above
            typer.echo(f"prefnav study create: could not write {links} ({exc.strerror}); the links are above", err=True)
            raise typer.Exit(1) from None
        typer.echo(f"links written to {links}")
    src = "PREFNAV_ADMIN_TOKEN" if settings.admin_token else "the token `prefnav serve` printed at its first start"
    typer.echo(f"experimenter API: {settings.base_url}/api, admin token from {src}")


def _write_links(path: Path, study, tokens, base_url: str, *, replace: bool) -> None:
    """The links as ``POST /api/studies`` answers them, in a file only its owner can read (the
    tokens are the participants' passwords); ``replace=False`` never touches an existing file."""
    doc = {"id": study.id, "name": study.name,
           "participants": [{"name": n, "token": t, "url": f"{base_url}/p/{t}"} for n, t in tokens]}
    target = path.with_name(path.name + ".tmp") if replace else path
    if replace:
        target.unlink(missing_ok=True)  # left by an interrupted write
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        json.dump(doc, f, indent=1)
    if replace:
        os.replace(target, path)


def _study_db(settings=None):
    """The database of ``settings`` (default: the current ones), migrated as ``prefnav serve`` would."""
    from server.db import Database
    from server.migrate import DatabaseUnreachable, upgrade

    settings = settings or _settings()
    try:
        upgrade(settings.url)
    except DatabaseUnreachable as exc:
        typer.echo(f"prefnav study: {exc}", err=True)
        raise typer.Exit(1) from None
    return Database(settings.url)


def _job_line(job: dict | None) -> str:
    if job is None:
        return "no job yet"
    line = f"{job['kind']} job of iteration {job['iteration']}: {job['status']}"
    if job["status"] in ("pending", "running") and job["attempts"]:
        line += f" (attempt {job['attempts'] + (job['status'] == 'pending')})"
    if job["status"] == "failed":
        line += f" after {job['attempts']} attempt{'s' if job['attempts'] != 1 else ''}"
    return line


def _k_of_n_text(v: dict) -> str:
    """``k of n`` judgements preferred w_best, its rate and Wilson 95 % CI, the ties and what is still out."""
    if not v["n"]:
        return f"no decisive judgement yet ({v['ties']} about equal, {v['total']} pairs)"
    lo, hi = v["ci95"]
    return (f"w_best preferred in {v['k']} of {v['n']} ({v['rate']:.0%}, 95% CI {lo:.0%}-{hi:.0%}); "
            f"{v['ties']} about equal; {v['total']} pairs")


@study_app.command("status")
def study_status(
    study_id: Optional[int] = typer.Argument(None, min=1, help="One study, in full (default: every study, a line each)."),
):
    """Where each study stands: state, round, what to do next, the latest background job."""
    from sqlalchemy import select

    from server import services as svc
    from server.errors import NotFound
    from server.models import Study

    db = _study_db()
    rels: dict = {}
    validation = None
    try:
        with db.read_session() as r:
            if study_id is None:
                rows = [svc.status(r, st) for st in r.scalars(select(Study).order_by(Study.id)).all()]
            else:
                try:
                    study = svc.get_study(r, study_id)
                except NotFound as exc:
                    raise typer.BadParameter(exc.message, param_hint="STUDY_ID") from None
                rows = [svc.status(r, study)]
                rels = {study.id: svc.reliability(r, study)}
                validation = svc.validation_result(r, study)
    finally:
        db.dispose()
    if not rows:
        typer.echo("no studies yet: prefnav study create, or the dashboard")
    for st in rows:
        typer.echo(f"study {st['id']} '{st['name']}': {st['state']}, iteration {st['iteration']} of {st['iterations']}, "
                   f"next: {st['next_action']}; {_job_line(st['job'])}")
        if study_id is None:
            continue
        if any(p["assigned"] for p in st["progress"]):
            for p in st["progress"]:
                typer.echo(f"  {p['name']}: {p['voted']} of {p['assigned']} votes this round")
        else:  # between rounds, or done: "0 of 0" for each would say nothing
            typer.echo(f"  no round open for votes; participants: {', '.join(p['name'] for p in st['progress'])}")
        typer.echo(f"  design: {svc.design_text(st['settings'])}")
        for p in rel["participants"] if (rel := rels.get(st["id"])) else []:
            typer.echo(f"  {p['name']}: {svc.reliability_text(p)}")
        if rel := rels.get(st["id"]):
            ag = rel["agreement"]
            ci = "" if ag["ci95"] is None else f", 95% CI [{ag['ci95'][0]:.2f}, {ag['ci95'][1]:.2f}]"
            alpha = "undefined" if ag["alpha"] is None else f"{ag['alpha']:.2f}"
            typer.echo(f"  agreement between participants: alpha {alpha}{ci} over {ag['units']} pairs judged by more than one")
        if st["w_best"] is not None:
            typer.echo(f"  w_best: {svc.P.describe(st['w_best'])}")
        if validation:  # only read for one study
            typer.echo(f"  validation: {_k_of_n_text(validation)}")
            if inc := validation.get("included"):
                typer.echo(f"  validation without {', '.join(inc['excluded'])} (excluded): {_k_of_n_text(inc)}")
        if st["job"] and st["job"]["error"] and st["job"]["status"] != "done":
            typer.echo("  last error: " + st["job"]["error"].rstrip().replace("\n", "\n    "))
        if st["next_action"] == "retry_job":
            typer.echo(f"  fix the cause, then: prefnav study retry {st['id']}")


@study_app.command("retry")
def study_retry(study_id: int = typer.Argument(..., min=1, help="The study whose failed job should run again.")):
    """Run a study's failed background job again (after its cause is fixed), with a fresh count of attempts."""
    from server import services as svc
    from server.errors import Conflict, NotFound

    db = _study_db()
    try:
        with db.session() as s:
            study = svc.retry_job(s, study_id)
            job = svc.status(s, study)["job"]
    except NotFound as exc:
        raise typer.BadParameter(exc.message, param_hint="STUDY_ID") from None
    except Conflict as exc:
        typer.echo(f"prefnav study retry: {exc.message}", err=True)
        raise typer.Exit(1) from None
    finally:
        db.dispose()
    typer.echo(f"study {study_id}: the {job['kind']} job of iteration {job['iteration']} is queued again; "
               "a running server's worker picks it up at its next poll")


def _change_exclusion(study_id: int, name: str, excluded: bool, reason: str | None) -> None:
    from server import services as svc
    from server.errors import Conflict, NotFound

    db = _study_db()
    try:
        with db.session() as s:
            entry = svc.set_excluded(s, study_id, name, excluded, reason)
    except NotFound as exc:
        raise typer.BadParameter(exc.message, param_hint="STUDY_ID/NAME") from None
    except Conflict as exc:
        typer.echo(f"prefnav study {'exclude' if excluded else 'include'}: {exc.message}", err=True)
        raise typer.Exit(1) from None
    finally:
        db.dispose()
    typer.echo(f"study {study_id}: {entry['participant']}'s votes are {'excluded from' if excluded else 'included in'} "
               f"the next training (logged at {entry['at']})")


@study_app.command("exclude")
def study_exclude(study_id: int = typer.Argument(..., min=1), name: str = typer.Argument(..., help="The participant's name."),
                  reason: Optional[str] = typer.Option(None, "--reason", help="A note kept in the log.")):
    """Leave a participant's votes out of the next training (the change is logged; `include` undoes it)."""
    _change_exclusion(study_id, name, True, reason)


@study_app.command("include")
def study_include(study_id: int = typer.Argument(..., min=1), name: str = typer.Argument(..., help="The participant's name."),
                  reason: Optional[str] = typer.Option(None, "--reason", help="A note kept in the log.")):
    """Take an excluded participant's votes into the next training again (logged)."""
    _change_exclusion(study_id, name, False, reason)


app.add_typer(study_app, name="study")


def _safe_url(url: str) -> str:
    """The database URL without its password (it goes to logs)."""
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)

