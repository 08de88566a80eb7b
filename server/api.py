"""REST routes: thin; authentication as dependencies, all logic in :mod:`server.services`."""
from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable
from typing import Annotated, Literal, TypeVar

from fastapi import APIRouter, Depends, HTTPException, Path, Query as Q, Request
from fastapi.responses import Response
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from server import services as svc
from server.errors import InvalidInput, ServiceError
from server.gzip_parts import Segment, accepts_gzip, gzip_join, plain_join
from server.models import Participant, Query, Study, Trajectory as TrajRow
from server.render import json_bytes, participant_view, side_part
from server.schemas import (ErrorOut, ExclusionChange, MeOut, NextOut, StudyCreate, StudyCreated, StudyStatus, VoteIn,
                            VoteOut)
from server.security import token_matches
from server.timing import SCOPE_KEY as TIMING_KEY
from sim.trajectory import Trajectory

T = TypeVar("T")
bearer = HTTPBearer(auto_error=False, description="Admin token or a participant's token")


def get_session(request: Request):
    """A write transaction; handlers commit it before answering, so the lock is short."""
    with request.app.state.db.session() as s:
        yield s


def get_read_session(request: Request):
    with request.app.state.db.read_session() as s:
        yield s


SessionDep = Annotated[Session, Depends(get_session)]
ReadSessionDep = Annotated[Session, Depends(get_read_session)]
#: Database ids are 32-bit: bigger numbers are refused with 422, not overflowed.
StudyId = Annotated[int, Path(ge=1, le=2**31 - 1)]
TrajId = Annotated[int, Path(ge=1, le=2**31 - 1)]
IterNo = Annotated[int, Path(ge=1, le=1000)]
Creds = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


def _unauthorised() -> HTTPException:
    return HTTPException(401, "missing bearer token", headers={"WWW-Authenticate": "Bearer"})


def require_admin(request: Request, session: ReadSessionDep, creds: Creds) -> None:
    if creds is None:
        raise _unauthorised()
    stored = svc.admin_token_hash(session, request.app.state.settings.admin_token)
    if stored is None or not token_matches(creds.credentials, stored):
        raise HTTPException(403, "not the experimenter's token")


#: Where :class:`TokenFirstRoute` leaves the participant it found (with the token it checked), so
#: that the route's own dependency does not look it up again.
CHECKED_PARTICIPANT = "prefnav.participant"


def token_owner(session: Session, token: str) -> Participant:
    """The participant whose token this is, read in ``session``; 403 if none."""
    p = svc.participant_by_token(session, token)
    if p is None:
        raise HTTPException(403, "not a participant token of any study")
    return p


async def participant_read(request: Request, creds: HTTPAuthorizationCredentials | None,
                           read: Callable[[Session, Participant], T]) -> T:
    """``read(session, participant)`` for the token's participant (401 / 403 first), the token
    check and the reads in one read transaction, on the event loop on SQLite and in one hop to
    the thread pool on a server database (``Database.reads_inline``): in a burst of votes the
    server's time is its CPU, and each hop between threads and each session (a BEGIN and a
    ROLLBACK) costs some (``tests/server/test_next_read_cost.py``)."""
    if creds is None:
        raise _unauthorised()
    db = request.app.state.db

    def run() -> T:
        with db.read_session() as session:
            return read(session, token_owner(session, creds.credentials))

    return run() if db.reads_inline else await run_in_threadpool(run)


async def require_participant(request: Request, creds: Creds) -> Participant:
    """Async, and its read as :func:`participant_read` does it (none when the route checked the
    token before the body): each hop waits for the interpreter, which the votes share. The
    participant comes detached from its read session, its columns loaded."""
    checked = request.scope.get(CHECKED_PARTICIPANT)
    if creds is not None and checked is not None and checked[0] == creds.credentials:
        return checked[1]
    return await participant_read(request, creds, lambda _session, participant: participant)


AdminDep = Annotated[None, Depends(require_admin)]
ParticipantDep = Annotated[Participant, Depends(require_participant)]


def _token_check(dependant):
    """The token check among a route's dependencies (``require_admin`` or ``require_participant``), if any."""
    for d in dependant.dependencies:
        if d.call in (require_admin, require_participant):
            return d.call
        if (found := _token_check(d)) is not None:
            return found
    return None


class TokenFirstRoute(APIRoute):
    """A route with a body checks the token before it reads the body: FastAPI reads and parses
    the body first, then solves the dependencies, so anyone could make the server read and
    parse up to the body limit for a 401. Routes without a body are left as they are."""

    def get_route_handler(self):
        handler = super().get_route_handler()
        check = _token_check(self.dependant) if self.body_field is not None else None
        if check is None:
            return handler

        def check_admin(request: Request, creds) -> None:
            with request.app.state.db.read_session() as session:
                require_admin(request, session, creds)

        async def token_first(request: Request):
            creds = await bearer(request)
            if check is require_admin:
                # The dependency checks it again: one indexed SELECT.
                await run_in_threadpool(check_admin, request, creds)
            else:
                participant = await require_participant(request, creds)  # 401 / 403 before the body
                request.scope[CHECKED_PARTICIPANT] = (creds.credentials, participant)
            return await handler(request)

        return token_first


#: What each refusal means where no route says more; every one has the body :class:`ErrorOut`.
REFUSALS = {
    401: "No bearer token.",
    403: "A token that is not the one this route takes (the admin's, or a participant's).",
    404: "No such study (or whatever the path names).",
    409: "A move the study's state does not allow; `state` and `iteration` say where it stands.",
    413: "A body over PREFNAV_MAX_BODY_BYTES, refused before it is read.",
    422: "An invalid body, query or path parameter: `errors` names each field (`detail` too).",
    431: "A request head over PREFNAV_MAX_HEADER_BYTES.",
    503: "More open connections than PREFNAV_MAX_CONNECTIONS; retry after `Retry-After` seconds.",
}


def refusals(*codes: int, **texts: str) -> dict:
    """OpenAPI ``responses`` for these statuses, all with the one error body; ``texts`` (``s404=...``)
    say what a status means on this route."""
    out = {}
    for code in codes:
        out[code] = {"model": ErrorOut, "description": texts.get(f"s{code}", REFUSALS[code])}
        if code == 401:
            out[code]["headers"] = {"WWW-Authenticate": {"description": "`Bearer`", "schema": {"type": "string"}}}
    return out


#: Refusals every route can give: they come before any route is chosen (server/limits.py).
ANY_ROUTE = refusals(413, 431, 503)
ADMIN_ONLY = (401, 403)
ADMIN_STUDY = (401, 403, 404, 422)
ADMIN_STUDY_MOVE = (401, 403, 404, 409, 422)

router = APIRouter(prefix="/api", route_class=TokenFirstRoute, responses=ANY_ROUTE)
#: The routes every participant calls at each pair (``server.app`` includes them first): a request
#: is matched against the routes in order, and twice (FastAPI matches, then handles), so these
#: come before the experimenter's dozen.
participant_router = APIRouter(prefix="/api", route_class=TokenFirstRoute, responses=ANY_ROUTE)


@router.get("/health", tags=["meta"])
def health(session: ReadSessionDep) -> dict:
    session.execute(select(1))
    return {"status": "ok"}


# ---------------------------------------------------------------- experimenter

@router.post("/studies", status_code=201, response_model=StudyCreated, tags=["experimenter"],
             responses=refusals(*ADMIN_ONLY, 422))
def create_study(body: StudyCreate, request: Request, session: SessionDep, _: AdminDep):
    overrides = body.model_dump(exclude={"name", "participants"}, exclude_none=True)
    if body.optimizer is not None:
        overrides["optimizer"] = body.optimizer.model_dump(exclude_none=True)
    if body.completion_redirect is not None and not body.recruitment:
        raise InvalidInput("completion_redirect: only a study with recruitment sends participants back",
                           field="completion_redirect")
    overrides.pop("recruitment", None)
    study, tokens = svc.create_study(session, body.name, body.participants, **overrides)
    join_token = svc.open_recruitment(session, study) if body.recruitment else None
    session.commit()  # committed before the answer (the session dependency commits only after it)
    request.app.state.notify()
    base = request.app.state.settings.base_url
    return {"id": study.id, "name": study.name, "state": study.state, "settings": study.settings,
            "participants": [{"name": n, "token": t, "url": f"{base}/p/{t}"} for n, t in tokens],
            "join_url": None if join_token is None else f"{base}/join/{join_token}"}


@router.get("/studies", response_model=list[StudyStatus], tags=["experimenter"], responses=refusals(*ADMIN_ONLY))
def list_studies(session: ReadSessionDep, _: AdminDep):
    return [svc.status(session, s) for s in session.scalars(select(Study).order_by(Study.id)).all()]


@router.get("/studies/{study_id}", response_model=StudyStatus, tags=["experimenter"], responses=refusals(*ADMIN_STUDY))
def get_study(study_id: StudyId, session: ReadSessionDep, _: AdminDep):
    return svc.status(session, svc.get_study(session, study_id))


@router.post("/studies/{study_id}/iterations", response_model=StudyStatus, tags=["experimenter"],
             responses=refusals(*ADMIN_STUDY_MOVE, s409="An iteration is open, being rendered or trained, or all are done."))
def start_iteration(study_id: StudyId, session: SessionDep, _: AdminDep):
    study = svc.start_iteration(session, study_id)
    session.commit()  # a second click after this answer must see the move (409), not repeat it
    return svc.status(session, study)


@router.get("/studies/{study_id}/iterations/{k}", tags=["experimenter"], responses=refusals(
    *ADMIN_STUDY, s404="No such study, or iteration k is beyond the study's, or it has no queries yet."))
def get_iteration(study_id: StudyId, k: IterNo, session: ReadSessionDep, _: AdminDep) -> dict:
    study = svc.get_study(session, study_id)
    total = study.settings["iterations"]
    validates = svc.has_validation(study)
    if k > total + validates:  # never: not a round that is still to come
        raise HTTPException(404, f"study {study_id} has {total} iteration{'' if total == 1 else 's'}" + (
            f"; k = {total + 1} is its validation" if validates else " and no validation"))
    kind = svc.VALIDATION if k == total + 1 else svc.OPTIMIZE
    qs = session.scalars(select(Query).where(Query.study_id == study.id, Query.kind == kind, Query.iteration == k)
                         .order_by(Query.index)).all()
    if not qs:
        raise HTTPException(404, f"iteration {k} of study {study_id} has no queries (yet)")
    out = []
    for q in qs:
        a, b = svc.sides(q)
        out.append({"query_id": q.id, "index": q.index, "participant": q.participant.name, "w1": q.w1, "w2": q.w2,
                    "first_is_a": q.first_is_a, "env_seed": q.env_seed, "trajectory_A": a, "trajectory_B": b,
                    "shown_at": svc.iso_utc(q.shown_at), "choice": q.vote.choice if q.vote else None,
                    "role": q.role, "repeat_of": q.repeat_of})
    return {"study_id": study.id, "iteration": k, "kind": kind, "queries": out}


@router.post("/studies/{study_id}/validation", response_model=StudyStatus, tags=["experimenter"],
             responses=refusals(*ADMIN_STUDY_MOVE, s409="Not every iteration is trained, or the validation ran or is off."))
def start_validation(study_id: StudyId, request: Request, session: SessionDep, _: AdminDep):
    st = svc.start_validation(session, study_id)
    session.commit()
    request.app.state.notify()
    return svc.status(session, st)


@router.post("/studies/{study_id}/retry", response_model=StudyStatus, tags=["experimenter"],
             responses=refusals(*ADMIN_STUDY_MOVE, s409="The study's latest job has not failed: nothing to retry."))
def retry_job(study_id: StudyId, request: Request, session: SessionDep, _: AdminDep):
    """Run the study's failed background job again (after its cause is fixed); 409 if none failed."""
    st = svc.retry_job(session, study_id)
    session.commit()
    request.app.state.notify()
    return svc.status(session, st)


@router.get("/studies/{study_id}/summary", tags=["experimenter"], responses=refusals(*ADMIN_STUDY))
def summary(study_id: StudyId, session: ReadSessionDep, _: AdminDep) -> dict:
    return svc.summary(session, svc.get_study(session, study_id))


@router.get("/studies/{study_id}/reliability", tags=["experimenter"], responses=refusals(*ADMIN_STUDY))
def reliability(study_id: StudyId, session: ReadSessionDep, _: AdminDep) -> dict:
    """Per participant: self-consistency on repeated pairs (and the study's reliability settings)."""
    return svc.reliability(session, svc.get_study(session, study_id))


@router.post("/studies/{study_id}/exclusions", tags=["experimenter"], responses=refusals(
    *ADMIN_STUDY_MOVE, s404="No such study, or it has no participant of that name.",
    s409="The participant is already so (`excluded`), or nobody would be left included."))
def change_exclusion(study_id: StudyId, body: ExclusionChange, session: SessionDep, _: AdminDep) -> dict:
    """Exclude a participant's votes from the next training, or include them again; the change is
    logged (``GET .../exclusions``, the export). The next training job rebuilds D_preference from
    the votes of the participants included then. 404: no such participant; 409: already so, or
    nobody would be left included."""
    entry = svc.set_excluded(session, study_id, body.participant, body.excluded, body.reason)
    session.commit()
    return entry


@router.get("/studies/{study_id}/exclusions", tags=["experimenter"], responses=refusals(*ADMIN_STUDY))
def exclusions(study_id: StudyId, session: ReadSessionDep, _: AdminDep) -> dict:
    """The log of exclusions and inclusions, oldest first, and who is excluded now."""
    study = svc.get_study(session, study_id)
    out = svc.excluded_ids(session, study.id)
    return {"id": study.id, "log": svc.exclusion_log(session, study),
            "excluded": [p.name for p in study.participants if p.id in out]}


#: A cell starting with one of these is a formula to Excel, LibreOffice and Google Sheets
#: (OWASP's CSV injection rule): a participant's ``request_id`` of ``=HYPERLINK(...)`` became a
#: link in the experimenter's sheet.
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(value):
    """A text cell as a sheet shows it, never run: a leading quote makes a formula text."""
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


#: The export's two formats, as the OpenAPI describes its 200 answer.
EXPORT_FORMATS = {200: {"description": "Every vote: JSON (with the settings, w_best, the validation, reliability and "
                                       "exclusions) or CSV (one row per query), as an attachment.",
                        "content": {"application/json": {"schema": {"type": "object"}},
                                    "text/csv": {"schema": {"type": "string"}}}}}


@router.get("/studies/{study_id}/export", tags=["experimenter"], response_class=Response,
            responses={**EXPORT_FORMATS, **refusals(*ADMIN_STUDY)})
def export(study_id: StudyId, session: ReadSessionDep, _: AdminDep, format: Literal["json", "csv"] = Q("json")):
    study = svc.get_study(session, study_id)
    votes = svc.export_votes(session, study)
    if format == "json":
        body = {"study": {"id": study.id, "name": study.name, "settings": study.settings, "w_best": study.w_best},
                "votes": votes, "validation": svc.validation_result(session, study),
                "reliability": svc.reliability(session, study), "exclusions": svc.exclusion_log(session, study)}
        return Response(json.dumps(body, indent=1), media_type="application/json",
                        headers={"Content-Disposition": f'attachment; filename="study-{study.id}.json"'})
    buf = io.StringIO()
    cols = ["query_id", "kind", "iteration", "index", "participant", "choice", "first_is_a", "env_seed",
            *[f"w_A_{n}" for n in svc.P.NAMES], *[f"w_B_{n}" for n in svc.P.NAMES], "shown_at", "voted_at", "request_id", "role", "repeat_of",
            "participant_excluded"]
    wr = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    wr.writeheader()
    for v in votes:
        # Numbers (negative w included) stay numbers: only text is neutralised.
        row = {k: csv_cell(x) for k, x in v.items()}
        row.update({f"w_A_{n}": x for n, x in zip(svc.P.NAMES, v["w_A"])})
        row.update({f"w_B_{n}": x for n, x in zip(svc.P.NAMES, v["w_B"])})
        wr.writerow(row)
    return Response(buf.getvalue(), media_type="text/csv",
                    headers={"Content-Disposition": f'attachment; filename="study-{study.id}.csv"'})


@router.get("/trajectories/{traj_id}", tags=["experimenter"], responses=refusals(
    *ADMIN_STUDY, s404="No trajectory with that id."))
def get_trajectory(traj_id: TrajId, session: ReadSessionDep, _: AdminDep) -> dict:
    row = session.get(TrajRow, traj_id)
    if row is None:
        raise HTTPException(404, f"no trajectory with id {traj_id}")
    view = participant_view(Trajectory.from_bytes(row.data))
    return {"id": row.id, "study_id": row.study_id, "w": row.w, "env_seed": row.env_seed,
            "controller": row.controller, **view}


# ---------------------------------------------------------------- participant

#: Built once, as the services' statements of a participant request are.
_SIDE_PAYLOADS = select(TrajRow.id, TrajRow.payload).where(TrajRow.id.in_(bindparam("ids", expanding=True)))


def _sides(session: Session, q: Query) -> list[tuple[int, bytes | Segment]]:
    """Sides A and B of the pair: each its trajectory id and its JSON after the opening brace,
    as the worker's stored segment (``trajectory.payload``, gzip-ready: sent as it is), or as
    bytes for a pair stored before migration 0009 (0008's zlib payload, inflated) or before 0008
    (no payload: built from the trajectory's file, ~20 ms a side, as it was at every request
    before). Not stored then: a GET would take the write lock votes wait on, for pairs only of
    the rounds rendered before the upgrade."""
    ids = svc.sides(q)
    stored = dict(session.execute(_SIDE_PAYLOADS, {"ids": list(ids)}).all())
    return [(tid, side_part(stored[tid], lambda tid=tid: session.scalar(select(TrajRow.data).where(TrajRow.id == tid))))
            for tid in ids]


def pair_etag(q: Query) -> str:
    """A pair's payload never changes: its query and the trajectory ids shown as A and B name it
    (nothing a participant does not see already: no w, no first_is_a). Weak: the gzip and the
    identity bodies differ byte for byte and share it (a strong tag must differ per coding)."""
    a, b = svc.sides(q)
    return f'W/"pair-v1-{q.id}-{a}-{b}"'


def _held(if_none_match: str | None, etag: str) -> bool:
    """``If-None-Match`` names ``etag``, compared weakly (as RFC 9110 has it for this header)."""
    if not if_none_match:
        return False
    tags = [t.strip().removeprefix("W/") for t in if_none_match.split(",")]
    return etag.removeprefix("W/") in tags or "*" in tags


SHOWN_NOT_STORED = "the pair could not be marked shown just now; ask for it again"


def next_answer(read: Session, participant: Participant, if_none_match: str | None = None,
                accept_encoding: str | None = None, refresh: bool = True) -> tuple[dict | Response, int | None]:
    """The next pair, found in the ``read`` session and answered with its sides' stored JSON (a
    waiting or done status as a dict), and the id of the pair whose first showing must be stamped
    (through the vote writer) before it is sent: None if shown before, or no pair. Only reads.

    A pair the client holds already (``If-None-Match`` names its ETag) is answered 304 without
    the ~0.5 MB payload, and without reading its sides. A pair goes gzipped where
    ``accept_encoding`` (the request's ``Accept-Encoding``) takes it: assembled from the sides the
    worker stored compressed, with nothing big compressed here (:mod:`server.gzip_parts`).

    ``refresh``: start ``read`` a new snapshot first. A caller that checked the token in ``read``
    a while before has a snapshot from then: rows committed since (a round the worker just
    rendered and the experimenter opened) are not in it. Off where the token was read in the
    same breath (the route's own hop), which saves a ROLLBACK and a BEGIN per request."""
    gzip_ok = accepts_gzip(accept_encoding)
    if refresh:
        # The participant is set aside first, or the rollback would expire it and cost a reload.
        if participant in read:
            read.expunge(participant)
        read.rollback()
    nxt = svc.next_for(read, participant)
    if nxt["status"] != "pair":
        return {"status": nxt["status"], "title": nxt["title"], "message": nxt["message"],
                **{k: nxt[k] for k in ("completion_code", "completion_redirect") if k in nxt}}, None
    q = nxt["query"]
    unshown = q.id if q.shown_at is None else None
    # A shared cache must not keep a participant's pair; the browser asks each time.
    headers = {"ETag": pair_etag(q), "Cache-Control": "private, no-cache"}
    if _held(if_none_match, headers["ETag"]):
        return Response(status_code=304, headers=headers), unshown
    # Sent as bytes: the sides are stored JSON, which as a dict would be parsed, validated
    # and encoded again at each request. The rest is encoded as FastAPI encodes a NextOut
    # (every field, null where unset), A and B last as in NextOut.
    head = NextOut(status="pair", query_id=q.id, kind=q.kind, iteration=q.iteration, pair_number=nxt["pair_number"],
                   pairs_this_round=nxt["pairs_this_round"], watch_to_vote=nxt["watch_to_vote"],
                   allow_equal=nxt["allow_equal"]).model_dump(mode="json", exclude={"A", "B"})
    (ta, a), (tb, b) = _sides(read, q)
    # The id first in each side, as the Side model has it.
    parts = [json_bytes(head)[:-1] + b',"A":{"trajectory_id":%d,' % ta, a, b',"B":{"trajectory_id":%d,' % tb, b, b"}"]
    if gzip_ok and all(isinstance(p, Segment) for p in (a, b)):
        # The stored sides as they are, between the few hundred bytes deflated here (0.2 ms
        # against ~130 ms to compress it all at level 9). GZipMiddleware passes an answer with
        # a Content-Encoding through untouched.
        return Response(gzip_join(parts), media_type="application/json",
                        headers={**headers, "Content-Encoding": "gzip", "Vary": "Accept-Encoding"}), unshown
    # Plain, for a client that takes no gzip, or a pair stored before migration 0009 (which
    # the gzip middleware compresses, as every pair was before).
    return Response(plain_join(parts), media_type="application/json", headers=headers), unshown


PARTICIPANT_ONLY = (401, 403)


@participant_router.get("/me", response_model=MeOut, tags=["participant"], responses=refusals(*PARTICIPANT_ONLY))
async def me_info(request: Request, creds: Creds):
    """Whose token this is, without touching any pair (a client's token check)."""
    return await participant_read(request, creds, lambda read, me: {
        "name": me.name, "study_id": me.study_id, "study_name": svc.get_study(read, me.study_id).name})


@participant_router.get("/me/next", response_model=NextOut, tags=["participant"], responses={
    304: {"description": "The pair named by If-None-Match is still the next one: the client has it."},
    **refusals(*PARTICIPANT_ONLY, 503, s503="Too many open connections, or the pair's first showing could not be "
                                             "stored just now: ask again.")})
async def me_next(request: Request, creds: Creds):
    """The next pair (with an ``ETag``: send it back as ``If-None-Match`` to get 304 while the
    pair is unchanged), or a waiting / done status."""
    # The first showing is awaited on the loop, not in a thread (see participant_read).
    inm, ae = request.headers.get("if-none-match"), request.headers.get("accept-encoding")
    answer, unshown = await participant_read(request, creds, lambda read, me: next_answer(read, me, inm, ae,
                                                                                          refresh=False))
    if unshown is not None:
        try:
            await request.app.state.votes.stamp_shown_async(unshown, request.scope.get(TIMING_KEY))
        except Exception:  # noqa: BLE001 - logged by the writer; the pair was not marked shown
            raise HTTPException(503, SHOWN_NOT_STORED) from None
    return answer


@participant_router.post("/me/votes", response_model=VoteOut, tags=["participant"], responses=refusals(
    *PARTICIPANT_ONLY, 404, 409, 422, 503, s404="The query is not one of this participant's.",
    s409='The pair was not shown yet, its round is not open, a different vote (same pair or request_id) is stored, '
         'or "equal" in a study without allow_equal.',
    s503="Too many open connections, or the vote could not be stored just now: send it again with the same "
         "request_id (nothing of it was stored)."))
async def me_vote(body: VoteIn, request: Request, me: ParticipantDep):
    # Written with the votes that arrive at the same time, in one transaction; answered only once
    # it committed (server.vote_batch), awaited on the event loop rather than in a thread.
    try:
        return await request.app.state.votes.cast_async(me, body.query_id, body.choice, body.request_id,
                                                        request.scope.get(TIMING_KEY))
    except ServiceError:
        raise
    except Exception:  # noqa: BLE001 - logged by the writer; nothing of this vote was stored
        raise HTTPException(503, "the vote could not be stored just now; send it again with the same request_id")
