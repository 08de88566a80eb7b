"""Study service: every domain rule and every database write, shared by the REST routes,
the CLI, the background worker and the participant UI.

State machine of a study (persisted in ``Study.state``)::

    draft --start--> collecting(1) --last vote--> training(1) --job--> ready(2) --start--> collecting(2)
    ... training(K) --job--> ready (all iterations done) --validation--> validating --last vote--> done

``Study.prepared`` is the last iteration whose queries are rendered (a background job renders
iteration 1 right after creation, iteration k+1 during training k). Any other move raises
:class:`Conflict` carrying the current state.
"""
from __future__ import annotations

import hashlib
import secrets
import threading
from collections import OrderedDict
from datetime import datetime

import numpy as np
from scipy.stats import binomtest
from sqlalchemy import bindparam, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, contains_eager, load_only, selectinload

from server.config import StudyDefaults, load
from server.errors import Conflict, InvalidInput, NotFound
from server.models import (AppSecret, Job, OptimizerState, Participant, ParticipantExclusion, Query, Study, Vote, as_utc,
                           utcnow)
from server.security import hash_token, new_token
from sim import params as P

OPTIMIZE, VALIDATION = "optimize", "validation"
#: The "about equal" answer (studies with ``allow_equal``), stored as such beside "A" and "B".
EQUAL = "equal"
ADMIN_KEY = "admin_token_hash"


# ---------------------------------------------------------------- admin token

def ensure_admin_token(session: Session, configured: str | None) -> str | None:
    """Return a newly generated admin token (to print once), or None when one exists/is configured."""
    if configured:
        return None
    if session.get(AppSecret, ADMIN_KEY) is not None:
        return None
    token = new_token()
    session.add(AppSecret(key=ADMIN_KEY, value=hash_token(token)))
    session.flush()
    return token


def admin_token_hash(session: Session, configured: str | None) -> str | None:
    if configured:
        return hash_token(configured)
    row = session.get(AppSecret, ADMIN_KEY)
    return row.value if row else None


# ---------------------------------------------------------------- studies

def study_settings(overrides: dict) -> dict:
    """Complete, validated settings of a new study (defaults + overrides)."""
    d = load(StudyDefaults).model_dump()
    d.update({"seed": 0, "auto_advance": False, "controller": None, "watch_to_vote": True, "optimizer": {},
              "allow_equal": False, "repeat_share": 0.0, "shared_share": 0.0,
              "attention_rate": 0.0, "attention_fail_share": 0.25})
    d.update({k: v for k, v in overrides.items() if v is not None})
    return d


def optimizer_config(settings: dict, n_participants: int):
    from preference import PreferenceConfig

    cfg = dict(settings.get("optimizer") or {})
    cfg["n_query"] = n_participants * int(settings["pairs_per_participant"])
    cfg["n_top"] = int(cfg.get("n_top", 10))
    return PreferenceConfig(**cfg)


def create_study(session: Session, name: str, participants: list[str], **overrides) -> tuple[Study, list[tuple[str, str]]]:
    """Create a study and its participants; queue the rendering of iteration 1.

    Returns the study and ``(name, token)`` pairs: the only time tokens exist in clear.
    """
    names = [p.strip() for p in participants]
    if not names or any(not n for n in names):
        raise InvalidInput("participants must be a non-empty list of non-empty names", field="participants")
    if len(set(names)) != len(names):
        raise InvalidInput("participant names must be unique", field="participants")
    settings = study_settings(overrides)
    per_round = len(names) * int(settings["pairs_per_participant"])
    if per_round < 2:  # Algorithm 2 compares at least two w per round
        raise InvalidInput(f"a round needs at least 2 pairs: {len(names)} participant(s) x pairs_per_participant "
                           f"{settings['pairs_per_participant']} gives {per_round}; add a participant or a pair",
                           field="pairs_per_participant")
    try:
        optimizer_config(settings, len(names))
    except ValueError as exc:
        raise InvalidInput(f"optimizer settings: {exc}", field="optimizer") from None
    study = Study(name=name, state="draft", iteration=0, prepared=0, settings=settings)
    session.add(study)
    session.flush()
    tokens = []
    for pos, n in enumerate(names):
        tok = new_token()
        session.add(Participant(study_id=study.id, name=n, position=pos, token_hash=hash_token(tok)))
        tokens.append((n, tok))
    session.add(Job(study_id=study.id, kind="prepare", iteration=1))
    session.flush()
    return study, tokens


# ---------------------------------------------------------------- recruitment links

#: An external participant id (``?pid=``, as recruitment platforms pass it): opaque, 1 to this many
#: printable characters. It is never stored (its hash with the study id is), logged or echoed.
EXTERNAL_ID_MAX = 128


def open_recruitment(session: Session, study: Study) -> str:
    """Give a study its public join token (returned once; its hash is stored) and completion code."""
    token = new_token()
    study.join_token_hash = hash_token(token)
    study.settings = {**study.settings, "recruitment": True, "completion_code": secrets.token_hex(4).upper()}
    session.flush()
    return token


def _external_hash(study_id: int, external_id: str) -> str:
    return hash_token(f"{study_id}\x1f{external_id}")


def valid_external_id(external_id: str | None) -> bool:
    return (external_id is not None and 0 < len(external_id) <= EXTERNAL_ID_MAX
            and all(c.isprintable() and not c.isspace() for c in external_id))


def join(session: Session, join_token: str, external_id: str | None) -> str:
    """The participant token of the slot of ``external_id`` in the study of ``join_token``: the
    slot it claimed before (a reload), else the next free one (lowest position, never claimed,
    no votes). Each call issues the slot a new participant token (only hashes are stored), so the
    latest link works. 404: no such link; 422: a bad ``pid`` (not echoed); 409: no slot free."""
    study = session.scalars(select(Study).where(Study.join_token_hash == hash_token(join_token))
                            .with_for_update()).first()
    if study is None or not study.settings.get("recruitment"):
        raise NotFound("no study has that recruitment link")
    if not valid_external_id(external_id):
        raise InvalidInput(f"pid: the external participant id must have 1 to {EXTERNAL_ID_MAX} printable characters "
                           "without spaces", field="pid")
    h = _external_hash(study.id, external_id)
    slot = next((p for p in study.participants if p.external_id_hash == h), None)
    if slot is None:
        voted = set(session.scalars(select(Query.participant_id).join(Vote).where(Query.study_id == study.id)))
        slot = next((p for p in study.participants if p.external_id_hash is None and p.id not in voted), None)
        if slot is None:
            raise Conflict("every participant slot of this study is taken")
        slot.external_id_hash = h
    token = new_token()
    slot.token_hash = hash_token(token)
    session.flush()
    return token


def completion(study: Study) -> dict:
    """What a recruited participant is shown once the study is done (nothing in other studies)."""
    if not study.settings.get("recruitment"):
        return {}
    return {"completion_code": study.settings.get("completion_code"),
            "completion_redirect": study.settings.get("completion_redirect")}


#: What a write transaction that takes many votes remembers (:func:`lock_studies`, :func:`prepare_votes`).
LOCKED_STUDIES, QUERIES, REQUEST_IDS, OPEN_LEFT = "locked_studies", "queries", "request_ids", "open_left"


def _this_transaction(session: Session, name: str) -> dict:
    """A dict that lives as long as the session's current transaction: what it says (a lock
    held, a count) is true only until the transaction ends."""
    tx = session.get_transaction()
    memo = session.info.get("prefnav.transaction")
    if memo is None or memo[0] is not tx:
        memo = session.info["prefnav.transaction"] = (tx, {})
    return memo[1].setdefault(name, {})


# The statements every participant request runs, built once: SQLAlchemy then skips building
# them and their cache keys at each request, ~30 % of a small SELECT's CPU (the token lookup:
# 136 against 193 us in process), which a burst of votes is bound by.
_STUDY = select(Study).where(Study.id == bindparam("study_id"))
_STUDY_LOCKED = _STUDY.with_for_update()
_BY_TOKEN = select(Participant).where(Participant.token_hash == bindparam("token_hash"))
#: Queries with their votes in the same SELECT (a query has at most one).
_WITH_VOTES = select(Query).outerjoin(Query.vote).options(contains_eager(Query.vote))
#: A participant's pairs of the open round, each with only what :func:`next_for`'s callers read
#: (which one comes next, its sides, whether it was shown and voted on), not each pair's two w
#: lists (parsed from JSON) and timestamps (parsed from text), twenty pairs a round: ~8 % of a
#: ``GET /api/me/next``'s CPU. Anything else read from them raises, instead of a SELECT each.
_OPEN_PAIRS = (select(Query).outerjoin(Query.vote)
               .options(load_only(Query.id, Query.kind, Query.iteration, Query.first_is_a, Query.traj1_id,
                                  Query.traj2_id, Query.shown_at, raiseload=True),
                        contains_eager(Query.vote).load_only(Vote.id, raiseload=True))
               .where(Query.study_id == bindparam("study_id"), Query.participant_id == bindparam("participant_id"),
                      Query.kind == bindparam("kind"), Query.iteration == bindparam("iteration"))
               .order_by(Query.index))


def get_study(session: Session, study_id: int, lock: bool = False) -> Study:
    if lock and (held := _this_transaction(session, LOCKED_STUDIES).get(study_id)) is not None:
        return held  # locked by this transaction already (lock_studies): no second SELECT
    study = session.scalars(_STUDY_LOCKED if lock else _STUDY, {"study_id": study_id}).first()
    if study is None:
        raise NotFound(f"no study with id {study_id}")
    return study


def _conflict(study: Study, message: str) -> Conflict:
    return Conflict(message, state=study.state, iteration=study.iteration)


def start_iteration(session: Session, study_id: int) -> Study:
    """Open the next iteration for votes (its queries must be rendered)."""
    study = get_study(session, study_id, lock=True)
    total = study.settings["iterations"]
    if failed := _failed_note(session, study):
        raise _conflict(study, failed)
    if study.state not in ("draft", "ready"):
        raise _conflict(study, f"cannot start an iteration while the study is {study.state}")
    if study.iteration >= total:
        raise _conflict(study, f"all {total} iterations are done; start the validation")
    nxt = study.iteration + 1
    if study.prepared < nxt:
        raise _conflict(study, f"iteration {nxt} is still being rendered; try again when the job is done")
    study.iteration = nxt
    study.state = "collecting"
    session.flush()
    return study


def _failed_note(session: Session, study: Study) -> str | None:
    """Why the study cannot move, when that is a job that failed for good, and what to do."""
    job = latest_job(session, study.id)
    if job is None or job.status != "failed":
        return None
    return (f"the {job.kind} job of iteration {job.iteration} failed after {job.attempts} "
            f"attempt{'' if job.attempts == 1 else 's'}; "
            f"fix its cause, then retry it (POST /api/studies/{study.id}/retry)")


def retry_job(session: Session, study_id: int) -> Study:
    """Queue the study's failed job again with a fresh count of attempts. Its last error stays
    on it until the next attempt ends, so the status says what is being retried."""
    study = get_study(session, study_id, lock=True)
    job = latest_job(session, study.id)
    if job is None or job.status != "failed":
        what = "has no job yet" if job is None else f"has no failed job (its latest, {job.kind}, is {job.status})"
        raise _conflict(study, f"nothing to retry: study {study_id} {what}")
    job.status, job.attempts, job.progress, job.not_before = "pending", 0, 0.0, None
    session.flush()
    return study


def has_validation(study: Study) -> bool:
    """Whether the study ends with a validation round (``validation_per_participant`` > 0)."""
    return int(study.settings["validation_per_participant"]) > 0


def start_validation(session: Session, study_id: int) -> Study:
    study = get_study(session, study_id, lock=True)
    total = study.settings["iterations"]
    if failed := _failed_note(session, study):
        raise _conflict(study, failed)
    if study.state in ("validating", "done"):
        if not has_validation(study):
            raise _conflict(study, f"the study is {study.state}: it has no validation (validation_per_participant 0)")
        ran = "is under way" if study.state == "validating" else "has run"
        raise _conflict(study, f"the study is {study.state}: its validation {ran}")
    if study.state != "ready" or study.iteration < total or study.w_best is None:
        raise _conflict(study, f"validation starts after all {total} iterations are trained")
    if not has_validation(study):
        # Only a study trained before such studies ended by themselves gets here: end it now.
        study.state = "done"
        session.flush()
        return study
    study.state = "validating"
    session.add(Job(study_id=study.id, kind="validation", iteration=total + 1))
    session.flush()
    return study


# ---------------------------------------------------------------- participants

def participant_by_token(session: Session, token: str) -> Participant | None:
    return session.scalars(_BY_TOKEN, {"token_hash": hash_token(token)}).first()


def _open_round(study: Study) -> tuple[str, int] | None:
    """``(kind, iteration)`` of the queries participants may answer now."""
    if study.state == "collecting":
        return OPTIMIZE, study.iteration
    if study.state == "validating":
        return VALIDATION, study.settings["iterations"] + 1
    return None


def _open_queries(study: Study):
    """The SQL conditions of :func:`_open_round`."""
    open_round = _open_round(study)
    return None if open_round is None else (Query.kind == open_round[0], Query.iteration == open_round[1])


#: The done message's link back to a recruitment study's ``completion_redirect``.
RETURN_LINK_TEXT = "Return to the recruitment site"


def _done(study: Study, why: str) -> dict:
    done = completion(study)
    extra = ""
    if done.get("completion_code"):
        extra = f"\n\nYour completion code: **{done['completion_code']}**"
        if done.get("completion_redirect"):
            extra += f"\n\n[{RETURN_LINK_TEXT}]({done['completion_redirect']})"
    return {"status": "done", "title": "Done, thank you!", "message": f"Done, thank you! {why}" + extra, **done}


def next_for(session: Session, participant: Participant) -> dict:
    """The participant's next unanswered pair, or a waiting / done status. Reads only, so a
    read session serves it (polls while waiting never queue on the write lock); a pair first
    shown is then stamped by :func:`mark_shown` in a write session."""
    study = get_study(session, participant.study_id)  # this session's view, not the caller's
    if study.state == "done":
        return _done(study, "All judgements of this study are in.")
    open_round = _open_round(study)
    if open_round is None:
        if study.state == "draft":  # before iteration 1: no round has ever been open
            if study.settings.get("auto_advance"):  # it opens by itself once rendered
                return {"status": "waiting", "title": "Starting soon",
                        "message": "The first round is being prepared; this page updates by itself when it opens."}
            return {"status": "waiting", "title": "Not started yet",
                    "message": "This study has not started yet; the experimenter starts it. "
                               "This page updates by itself when it does."}
        return {"status": "waiting", "title": "Waiting for the next round",
                "message": "Waiting for the next round; this page updates by itself."}
    # The votes come in the same SELECT, not one lazy load per query.
    mine = session.scalars(_OPEN_PAIRS, {"study_id": study.id, "participant_id": participant.id,
                                         "kind": open_round[0], "iteration": open_round[1]}).all()
    if not mine:  # the round is open but its pairs are still rendering (the validation's)
        return {"status": "waiting", "title": "Waiting for the next round",
                "message": "The next round is being prepared; this page updates by itself when it is ready."}
    pending = [q for q in mine if q.vote is None]
    if not pending and study.state == "validating":
        # Validation is the last round: a participant who has answered all of it has nothing
        # left, so a recruited one gets the code now instead of waiting for the slowest.
        return _done(study, "Your part of this study is done.")
    if not pending:
        return {"status": "waiting", "title": "Waiting for the next round",
                "message": "Thank you! Waiting for the others to finish this round."}
    q = pending[0]
    return {"status": "pair", "query": q, "pair_number": len(mine) - len(pending) + 1, "pairs_this_round": len(mine),
            "kind": q.kind, "iteration": q.iteration, "watch_to_vote": bool(study.settings.get("watch_to_vote", True)),
            "allow_equal": allows_equal(study)}


def mark_shown(session: Session, *query_ids: int) -> None:
    """Record when queries were first shown; a later showing keeps the first time."""
    session.execute(update(Query).where(Query.id.in_(query_ids), Query.shown_at.is_(None)).values(shown_at=utcnow()))


def lock_studies(session: Session, study_ids: set[int]) -> None:
    """Lock the studies a write transaction will cast votes in, in one statement that each
    :func:`cast_vote` would otherwise repeat (``get_study(lock=True)`` finds them then). Taken
    before the transaction locks any query row (a first showing's UPDATE): two replicas' batches
    on PostgreSQL then never hold a query and wait for a study while the other holds the study and
    waits for the query; in id order, never in a circle over studies either."""
    if study_ids:
        studies = session.scalars(select(Study).where(Study.id.in_(study_ids)).order_by(Study.id).with_for_update()).all()
        _this_transaction(session, LOCKED_STUDIES).update({st.id: st for st in studies})


def prepare_votes(session: Session, query_ids: set[int], request_ids: set[tuple[int, str]]) -> None:
    """Before a write transaction casts many votes (``server.vote_batch``), after
    :func:`lock_studies`: load their queries (with their votes) and look up which
    ``(participant, request_id)`` are taken, one statement each, where each :func:`cast_vote`
    would otherwise take its own. Each statement runs with the write lock held and waits for the
    interpreter the server's other threads share, so a batch's SQL grows with their number."""
    if query_ids:
        # Held here: the session's identity map keeps only weak references.
        _this_transaction(session, QUERIES).update(
            (q.id, q) for q in session.scalars(_WITH_VOTES.where(Query.id.in_(query_ids))))
    if request_ids:
        # Which of these (participant, request_id) are taken: a vote whose pair has none and
        # whose request_id is free is added without a savepoint, and written with the others.
        known = _this_transaction(session, REQUEST_IDS)
        rows = session.execute(select(Vote.participant_id, Vote.request_id).where(
            Vote.participant_id.in_({p for p, _ in request_ids}), Vote.request_id.in_({r for _, r in request_ids}))).all()
        taken = set(map(tuple, rows))
        known.update((key, key in taken) for key in request_ids)


def sides(q: Query) -> tuple[int, int]:
    """Trajectory ids shown as A and B."""
    return (q.traj1_id, q.traj2_id) if q.first_is_a else (q.traj2_id, q.traj1_id)


def cast_vote(session: Session, participant: Participant, query_id: int, choice: str, request_id: str) -> tuple[Vote, bool]:
    """Store a vote; returns ``(vote, replayed)``. Idempotent per ``request_id``.

    The last vote of an iteration moves the study to training and queues the job in the same
    transaction, so an acknowledged vote and its consequence are committed together.

    Only a pair already shown (``shown_at``, stamped by ``/api/me/next`` and the viewer) takes a
    vote: ids are sequential, and a participant must not judge their later pairs unseen.

    This runs under the write lock that every vote queues on, so the usual case is kept to
    four statements: the unique constraints on (participant, request_id) and on the query
    stand in for looking first. Only a refused insert (a replay, a contradiction) or a query
    that is not open looks at what is stored, in :func:`_settle_vote`.
    """
    if choice not in ("A", "B", EQUAL):
        raise InvalidInput("choice must be 'A', 'B' or 'equal'", field="choice")
    study = get_study(session, participant.study_id, lock=True)
    if choice == EQUAL and not allows_equal(study):
        # 409, not 422: "equal" is a valid answer, which this study's settings do not take.
        raise Conflict("choice 'equal' is not an answer of this study (its setting allow_equal is off): "
                       "choose 'A' or 'B'", allow_equal=False)
    q = session.get(Query, query_id)
    if (q is not None and q.participant_id == participant.id and q.shown_at is not None
            and (q.kind, q.iteration) == _open_round(study)):
        known = _this_transaction(session, REQUEST_IDS)
        key = (participant.id, request_id)
        if known.get(key) is False and query_id in _this_transaction(session, QUERIES) and q.vote is None:
            # Neither unique constraint can refuse it (prepare_votes looked; this transaction
            # holds the write lock): no savepoint, and its INSERT waits for the next flush,
            # one for all such votes of the batch. ``vote.id`` is set by that flush.
            vote = Vote(query=q, participant_id=participant.id, choice=choice, request_id=request_id)
            session.add(vote)
            known[key] = True
            _close_round_if_answered(session, study)
            return vote, False
        session.flush()  # what is pending fails here as itself, not as this vote's IntegrityError
        try:
            # A savepoint, so that a refused insert undoes only itself: votes written together
            # in one transaction (server.vote_batch) keep theirs. Made inside it (``query=q``
            # sets ``q.vote``, which its rollback undoes), so that a later vote of the
            # transaction on the same pair sees this one.
            with session.begin_nested():
                vote = Vote(query=q, participant_id=participant.id, choice=choice, request_id=request_id)
                session.add(vote)
        except IntegrityError:
            pass
        else:
            _close_round_if_answered(session, study)
            return vote, False
    return _settle_vote(session, participant, query_id, choice, request_id)


def allows_equal(study: Study) -> bool:
    """Whether the study takes the "about equal" answer (studies made before it existed: no)."""
    return bool(study.settings.get("allow_equal", False))


def design_text(settings: dict) -> str:
    """The study's reliability settings in words (``prefnav study status``)."""
    parts = ["answers: A, B or about equal" if settings.get("allow_equal") else "answers: A or B (forced choice)",
             f"repeats {float(settings.get('repeat_share') or 0):.0%} of earlier pairs",
             f"pairs of others {float(settings.get('shared_share') or 0):.0%}",
             f"attention checks {float(settings.get('attention_rate') or 0):.0%} of pairs "
             f"(flagged above {float(settings.get('attention_fail_share', 0.25)):.0%} failed)"]
    return "; ".join(parts)


def _close_round_if_answered(session: Session, study: Study) -> None:
    """Called after each stored vote. The open round's unanswered queries are counted once per
    transaction and study, then counted down: the study is locked (``get_study(lock=True)``),
    so no other transaction adds votes to it meanwhile."""
    left = _this_transaction(session, OPEN_LEFT)
    key = (study.id, _open_round(study))
    if key in left:
        left[key] -= 1
    else:
        left[key] = session.scalar(select(func.count()).select_from(Query).outerjoin(Vote, Vote.query_id == Query.id)
                                   .where(Query.study_id == study.id, *_open_queries(study), Vote.id.is_(None)))
    if left[key] == 0:
        if study.state == "collecting":
            study.state = "training"
            session.add(Job(study_id=study.id, kind="train", iteration=study.iteration))
        else:
            study.state = "done"
        session.flush()


def _settle_vote(session: Session, participant: Participant, query_id: int, choice: str, request_id: str) -> tuple[Vote, bool]:
    """A vote that could not simply be inserted: the stored one if this is a replay, else why not."""
    existing = session.scalars(select(Vote).where(Vote.participant_id == participant.id,
                                                  Vote.request_id == request_id)).first()
    if existing is not None:
        if existing.query_id != query_id or existing.choice != choice:
            raise Conflict("this request_id was already used for a different vote",
                           query_id=existing.query_id, choice=existing.choice)
        return existing, True
    study = get_study(session, participant.study_id)
    q = session.get(Query, query_id)
    if q is None or q.participant_id != participant.id:
        raise NotFound(f"no query {query_id} assigned to you")
    if q.vote is not None:
        if q.vote.choice == choice:
            return q.vote, True
        raise Conflict(f"query {query_id} already has the vote {q.vote.choice}", choice=q.vote.choice)
    if (q.kind, q.iteration) != _open_round(study):
        raise _conflict(study, f"query {query_id} is not open for votes")
    if q.shown_at is None:  # pairs are judged in the order they are shown, each after it was shown
        raise Conflict(f"query {query_id} has not been shown to you yet; GET /api/me/next gives your next pair")
    raise Conflict("a concurrent vote on this query or with this request_id won; fetch it again")


# ---------------------------------------------------------------- reading

def is_tie(q: Query) -> bool:
    """The vote on ``q`` is "about equal"."""
    return q.vote is not None and q.vote.choice == EQUAL


def _winner_loser(q: Query) -> tuple[list, list]:
    """``(w_winner, w_loser)`` of a decisive vote (never called for a tie)."""
    a_is_1 = q.first_is_a
    chose_1 = (q.vote.choice == "A") == a_is_1
    return (q.w1, q.w2) if chose_1 else (q.w2, q.w1)


def preferences_of(session: Session, study_id: int, iteration: int) -> list[tuple[list, list]]:
    """D_preference's new judgements of an iteration, ``(w_winner, w_loser)`` each.

    "About equal" votes are left out. The paper's Bradley-Terry likelihood,
    P(w1 > w2) = 1 / (1 + exp(f(w2) - f(w1))), has no term for a tie, and splitting a tie into
    half a win each way would pull f(w1) and f(w2) together as if a tie were evidence of equal
    utility at full weight. Modelling ties needs an extension with its own parameter (Davidson
    1970: P(tie) proportional to nu * sqrt(P(w1 > w2) P(w2 > w1))), which the utility net does not
    have; so ties are stored, exported and counted, and not fitted."""
    qs = session.scalars(select(Query).where(Query.study_id == study_id, Query.kind == OPTIMIZE,
                                             Query.iteration == iteration, Query.role.is_(None))
                         .order_by(Query.index)).all()
    # Repeats and attention checks (role set) never enter D_preference: a repeat's pair is in
    # it once already, through its original.
    return [_winner_loser(q) for q in qs if q.vote is not None and not is_tie(q)]


def training_preferences(session: Session, study_id: int, iteration: int) -> list[tuple[list, list]]:
    """D_preference as the training job of ``iteration`` rebuilds it: the decisive votes on the
    optimiser's own pairs (no repeat, no check, no tie) of rounds 1 to ``iteration``, in round and
    pair order, of the participants included now (:func:`excluded_ids`). With nobody excluded it
    is the D_preference of the stored optimizer plus round ``iteration``'s votes, in the same order."""
    out_ids = excluded_ids(session, study_id)
    qs = session.scalars(select(Query).options(selectinload(Query.vote))
                         .where(Query.study_id == study_id, Query.kind == OPTIMIZE, Query.iteration <= iteration,
                                Query.role.is_(None)).order_by(Query.iteration, Query.index)).all()
    return [_winner_loser(q) for q in qs if q.vote is not None and not is_tie(q) and q.participant_id not in out_ids]


# ---------------------------------------------------------------- exclusion

def excluded_ids(session: Session, study_id: int) -> set[int]:
    """Participants whose votes the next training leaves out: those whose latest change is an exclusion."""
    latest: dict[int, bool] = {}
    for row in session.scalars(select(ParticipantExclusion).where(ParticipantExclusion.study_id == study_id)
                               .order_by(ParticipantExclusion.id)):
        latest[row.participant_id] = row.excluded
    return {pid for pid, out in latest.items() if out}


def set_excluded(session: Session, study_id: int, name: str, excluded: bool, reason: str | None = None) -> dict:
    """Exclude a participant's votes from the next training (``excluded``) or include them again;
    logged. 404: no such participant; 409: already so, or it would leave no one included."""
    study = get_study(session, study_id, lock=True)
    p = next((p for p in study.participants if p.name == name), None)
    if p is None:
        raise NotFound(f"study {study_id} has no participant of that name")
    out = excluded_ids(session, study_id)
    if (p.id in out) == excluded:
        raise Conflict(f"the participant is already {'excluded' if excluded else 'included'}",
                       excluded=excluded)
    if excluded and len(out | {p.id}) >= len(study.participants):
        raise Conflict("excluding this participant would leave no votes to train on")
    row = ParticipantExclusion(study_id=study_id, participant_id=p.id, excluded=excluded, reason=reason)
    session.add(row)
    session.flush()
    return exclusion_entry(row, p.name)


def exclusion_entry(row: ParticipantExclusion, name: str) -> dict:
    return {"id": row.id, "participant": name, "excluded": row.excluded, "reason": row.reason,
            "at": iso_utc(row.created_at)}


def exclusion_log(session: Session, study: Study) -> list[dict]:
    """Every change, oldest first (the export's ``exclusions``, ``GET .../exclusions``)."""
    names = {p.id: p.name for p in study.participants}
    return [exclusion_entry(r, names.get(r.participant_id, "?"))
            for r in session.scalars(select(ParticipantExclusion).where(ParticipantExclusion.study_id == study.id)
                                     .order_by(ParticipantExclusion.id))]


def latest_job(session: Session, study_id: int) -> Job | None:
    return session.scalars(select(Job).where(Job.study_id == study_id).order_by(Job.id.desc())).first()


def status(session: Session, study: Study) -> dict:
    """State, progress per participant of the open round, job status, next action."""
    cond = _open_queries(study)
    progress = []
    for p in study.participants:
        if cond is None:
            progress.append({"name": p.name, "assigned": 0, "voted": 0})
            continue
        qs = session.scalars(select(Query).where(Query.participant_id == p.id, *cond)).all()
        progress.append({"name": p.name, "assigned": len(qs), "voted": sum(q.vote is not None for q in qs)})
    job = latest_job(session, study.id)
    total = study.settings["iterations"]
    if job is not None and job.status == "failed":
        nxt = "retry_job"  # nothing moves until it runs: its error is in the status
    elif study.state in ("draft", "ready") and study.iteration < total:
        nxt = "start_iteration" if study.prepared > study.iteration else "wait_for_render"
    elif study.state == "ready":
        nxt = "start_validation"
    elif study.state == "validating" and job is not None and job.kind == "validation" \
            and job.status in ("pending", "running"):
        nxt = "wait_for_render"  # the validation pairs are not there yet: nobody can vote
    else:
        nxt = {"collecting": "wait_for_votes", "training": "wait_for_training", "validating": "wait_for_votes",
               "done": "none"}.get(study.state, "none")
    return {
        "id": study.id, "name": study.name, "state": study.state, "iteration": study.iteration,
        "iterations": total, "prepared": study.prepared, "next_action": nxt, "progress": progress,
        "job": None if job is None else {"kind": job.kind, "iteration": job.iteration, "status": job.status,
                                         "attempts": job.attempts, "error": job.error, "progress": job.progress,
                                         "not_before": job.not_before},
        "settings": study.settings, "w_best": study.w_best, "created_at": study.created_at,
    }


def _k_of_n(qs: list[Query]) -> dict:
    # k of n counts decisive votes; an "about equal" is neither a win nor a loss of w_best.
    ties = sum(is_tie(q) for q in qs)
    voted = [q for q in qs if q.vote is not None and not is_tie(q)]
    k = sum(_winner_loser(q)[0] == q.w1 for q in voted)  # w1 is w_best in validation queries
    n = len(voted)
    if n == 0:
        return {"k": 0, "n": 0, "ties": ties, "total": len(qs), "ci95": None}
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return {"k": k, "n": n, "ties": ties, "total": len(qs), "rate": k / n, "ci95": [float(ci.low), float(ci.high)]}


def validation_result(session: Session, study: Study) -> dict | None:
    """w_best's validation over every participant's judgements; with someone excluded now, also
    ``included``: the same figures over the included participants' judgements only (what a
    reviewer asks of a study that excluded an inattentive participant)."""
    qs = session.scalars(select(Query).where(Query.study_id == study.id, Query.kind == VALIDATION)).all()
    if not qs:
        return None
    out = _k_of_n(qs)
    excluded = excluded_ids(session, study.id)
    if excluded:
        out["included"] = {**_k_of_n([q for q in qs if q.participant_id not in excluded]),
                           "excluded": sorted(p.name for p in study.participants if p.id in excluded)}
    return out


def decode_optimizer(blob: bytes):
    """An :class:`OptimizerState` row's bytes as the Algorithm 2 driver."""
    import io

    import torch

    from preference import PreferenceOptimizer

    return PreferenceOptimizer.from_state_dict(torch.load(io.BytesIO(blob), map_location="cpu", weights_only=False))


def load_optimizer(session: Session, study: Study, iteration: int | None = None):
    """The Algorithm 2 driver as stored after ``iteration`` (default: the latest)."""
    stmt = select(OptimizerState).where(OptimizerState.study_id == study.id)
    if iteration is not None:
        stmt = stmt.where(OptimizerState.iteration == iteration)
    row = session.scalars(stmt.order_by(OptimizerState.iteration.desc())).first()
    if row is None:
        return None, None
    return decode_optimizer(row.state), row


def summary(session: Session, study: Study) -> dict:
    opt, row = load_optimizer(session, study)
    candidates = []
    if opt is not None and len(opt.collected_params):
        # What best() ranks: D_params without the W_new drawn after the latest votes, so the
        # top candidate is w_best.
        W = opt.collected_params
        mu, sd = opt.mean_std(W)
        queried, judged = {}, {}  # rendered into a query (voted or not); in a voted one
        for q in session.scalars(select(Query).options(selectinload(Query.vote))
                                 .where(Query.study_id == study.id, Query.kind == OPTIMIZE)).all():
            for w in (q.w1, q.w2):
                key = tuple(np.round(w, 9))
                queried[key] = queried.get(key, 0) + 1
                judged[key] = judged.get(key, 0) + (q.vote is not None)
        for w, m, s in zip(W, mu, sd):
            key = tuple(np.round(w, 9))
            candidates.append({"w": [float(x) for x in w], "mu": float(m), "sigma": float(s),
                               "times_queried": queried.get(key, 0), "times_judged": judged.get(key, 0)})
        candidates.sort(key=lambda c: -c["mu"])
    votes_per = {p.name: 0 for p in study.participants}
    agree = total = 0
    for q in session.scalars(select(Query).where(Query.study_id == study.id)).all():
        if q.vote is None:
            continue
        votes_per[q.participant.name] += 1
        if opt is not None and q.kind == OPTIMIZE and q.role is None and not is_tie(q):
            win, lose = _winner_loser(q)
            mu2, _ = opt.mean_std(np.array([win, lose]))
            agree += int(mu2[0] > mu2[1])
            total += 1
    history = [{"iteration": r.iteration, "w_best": r.best_w, "mu": r.best_mu}
               for r in session.scalars(select(OptimizerState).where(OptimizerState.study_id == study.id)
                                        .order_by(OptimizerState.iteration)).all() if r.iteration > 0]
    return {
        "id": study.id, "state": study.state, "iteration": study.iteration,
        # Before the first votes the net is untrained: its mu and sigma are prior draws.
        "preferences_fitted": 0 if opt is None else len(opt.preferences[0]),
        "candidates": candidates,
        "w_best": study.w_best or (None if row is None or row.iteration == 0 else row.best_w),
        "param_names": list(P.NAMES), "votes_per_participant": votes_per,
        "model_agreement": None if total == 0 else {"agree": agree, "of": total, "rate": agree / total},
        "history": history, "validation": validation_result(session, study),
    }


def export_votes(session: Session, study: Study) -> list[dict]:
    rows = []
    out_ids = excluded_ids(session, study.id)
    qs = session.scalars(select(Query).where(Query.study_id == study.id).order_by(Query.kind, Query.iteration, Query.index)).all()
    for q in qs:
        if q.vote is None:
            continue
        w_a, w_b = (q.w1, q.w2) if q.first_is_a else (q.w2, q.w1)
        win = None if is_tie(q) else _winner_loser(q)[0]
        rows.append({
            "query_id": q.id, "kind": q.kind, "iteration": q.iteration, "index": q.index,
            "participant": q.participant.name, "choice": q.vote.choice, "w_A": w_a, "w_B": w_b,
            "w_winner": win, "first_is_a": q.first_is_a, "env_seed": q.env_seed,
            "trajectory_A": sides(q)[0], "trajectory_B": sides(q)[1],
            "shown_at": iso_utc(q.shown_at), "voted_at": iso_utc(q.vote.created_at), "request_id": q.vote.request_id,
            "role": q.role, "repeat_of": q.repeat_of, "participant_excluded": q.participant_id in out_ids,
        })
    return rows


# ---------------------------------------------------------------- reliability

def outcome(q: Query) -> str | None:
    """A vote as what it says of the two w, whichever side showed which: "w1", "w2" or "equal"."""
    if q.vote is None:
        return None
    if is_tie(q):
        return EQUAL
    return "w1" if (q.vote.choice == "A") == q.first_is_a else "w2"


def self_consistency(queries: list[Query]) -> dict:
    """Of one participant's answered repeats whose original is answered: how many say the same
    of the two w (a tie and a tie agree). ``rate`` None without any."""
    by_id = {q.id: q for q in queries}
    same = of = 0
    for q in queries:
        if q.role != "repeat" or q.vote is None or (orig := by_id.get(q.repeat_of)) is None or orig.vote is None:
            continue
        of += 1
        same += outcome(q) == outcome(orig)
    return {"same": same, "of": of, "rate": None if of == 0 else same / of}


def _unit_key(q: Query) -> tuple:
    """A pair of runs: the env seed and the two w, whichever is w1 and whichever side showed it
    (the optimiser may propose one pair of w twice in a round, rendered from two seeds: two
    pairs of runs, which may rightly be judged apart)."""
    return (q.env_seed, *sorted((tuple(np.round(q.w1, 9)), tuple(np.round(q.w2, 9)))))


def _unit_value(q: Query) -> str:
    """What the vote on ``q`` says in its unit's own order of the two w."""
    o = outcome(q)
    if o == EQUAL:
        return o
    win = q.w1 if o == "w1" else q.w2
    return "first" if tuple(np.round(win, 9)) == _unit_key(q)[1] else "second"


#: Optimizer states by the digest of their stored bytes: the reliability figures (polled by the
#: dashboard) read one per iteration, and unpickling a net costs far more than reading its bytes.
_STATES: OrderedDict = OrderedDict()
_STATES_MAX = 64
_STATES_LOCK = threading.Lock()  # request threads share the cache and its nets


def _optimizer_at(session: Session, study: Study, iteration: int):
    """The Algorithm 2 driver as stored after ``iteration``, or None."""
    blob = session.scalar(select(OptimizerState.state).where(OptimizerState.study_id == study.id,
                                                             OptimizerState.iteration == iteration))
    if blob is None:
        return None
    key = hashlib.sha256(blob).digest()
    if key not in _STATES:
        _STATES[key] = decode_optimizer(blob)
        while len(_STATES) > _STATES_MAX:
            _STATES.popitem(last=False)
    _STATES.move_to_end(key)
    return _STATES[key]


def held_out_agreement(session: Session, study: Study, scored: list[Query]) -> dict[int, bool]:
    """For each decisive vote on an optimiser's pair of iteration k: does the net trained on the
    votes before it (iteration k-1's stored state, which never saw this vote) give the chosen w
    the higher mu? Iteration 1's votes have no such net (it is untrained then) and are left out."""
    by_iteration: dict[int, list[Query]] = {}
    for q in scored:
        by_iteration.setdefault(q.iteration, []).append(q)
    agrees: dict[int, bool] = {}
    with _STATES_LOCK:
        for k, group in sorted(by_iteration.items()):
            opt = _optimizer_at(session, study, k - 1) if k >= 2 else None
            if opt is None:
                continue
            wl = [_winner_loser(q) for q in group]
            mu_w, _ = opt.mean_std(np.array([w for w, _ in wl]))
            mu_l, _ = opt.mean_std(np.array([lo for _, lo in wl]))
            agrees.update({q.id: bool(a > b) for q, a, b in zip(group, mu_w, mu_l)})
    return agrees


def reliability(session: Session, study: Study, model: bool = True) -> dict:
    """Reliability figures (``GET /api/studies/{id}/reliability``, the export, ``study status``).

    Per participant: self-consistency on their repeats; held-out agreement of the model with
    their own decisive votes on the optimiser's pairs (:func:`held_out_agreement`: each vote
    against the net trained before it, the share where mu of the chosen w is higher); the median
    seconds from a pair's first showing to its vote. Per study: agreement between participants
    on pairs answered by more than one (each participant's first answer), Krippendorff's alpha
    for nominal data with a 95% bootstrap interval (:mod:`server.reliability`)."""
    from server import attention
    from server.reliability import alpha_with_ci

    qs = session.scalars(select(Query).options(selectinload(Query.vote))
                         .where(Query.study_id == study.id).order_by(Query.id)).all()
    scored = [q for q in qs if q.kind == OPTIMIZE and q.role is None and q.vote is not None and not is_tie(q)]
    out_ids = excluded_ids(session, study.id)
    agrees = held_out_agreement(session, study, scored) if model else {}
    out = []
    for p in study.participants:
        mine = [q for q in qs if q.participant_id == p.id]
        own = [agrees[q.id] for q in mine if q.id in agrees]
        times = [(as_utc(q.vote.created_at) - as_utc(q.shown_at)).total_seconds()
                 for q in mine if q.vote is not None and q.shown_at is not None]
        out.append({"name": p.name, "votes": sum(q.vote is not None for q in mine),
                    "self_consistency": self_consistency(mine),
                    "model_agreement": {"same": sum(own), "of": len(own), "rate": sum(own) / len(own) if own else None},
                    "median_judge_s": float(np.median(times)) if times else None,
                    "attention": attention.figures(mine, float(study.settings.get("attention_fail_share", 0.25))),
                    "excluded": p.id in out_ids})
    units: dict[tuple, dict[int, str]] = {}
    for q in qs:
        if q.kind == OPTIMIZE and q.vote is not None and q.role in (None, "repeat"):
            units.setdefault(_unit_key(q), {}).setdefault(q.participant_id, _unit_value(q))
    agreement = alpha_with_ci([list(v.values()) for v in units.values()], seed=int(study.settings.get("seed", 0)))
    return {"id": study.id, "participants": out, "agreement": agreement,
            "settings": {k: study.settings.get(k) for k in ("allow_equal", "repeat_share", "shared_share",
                                                                  "attention_rate", "attention_fail_share")}}


def _share(fig: dict) -> str:
    return "none yet" if not fig["of"] else f"{fig['rate']:.0%} ({fig['same']} of {fig['of']})"


def reliability_text(p: dict) -> str:
    """One participant's reliability figures in words (``prefnav study status ID``)."""
    t = p["median_judge_s"]
    a = p["attention"]
    checks = "none yet" if not a["of"] else f"{a['passed']} of {a['of']} passed" + (", FLAGGED" if a["flagged"] else "")
    return (f"self-consistency {_share(p['self_consistency'])}, model agreement {_share(p['model_agreement'])}, "
            f"median time to judge {'-' if t is None else f'{t:.1f} s'}, attention checks {checks}"
            + ("; EXCLUDED from training" if p.get("excluded") else ""))


def iso_utc(t: datetime | None) -> str | None:
    if t is None:
        return None
    return as_utc(t).isoformat().replace("+00:00", "Z")  # as the schemas' UTCTime

