"""Group commit of votes: one transaction, and one fsync, for all the votes that arrive together.

Why: every vote is a write transaction behind the database's one write lock, and on SQLite with
``synchronous=FULL`` each commit waits for an fsync. ``benchmarks/vote_breakdown.py`` measured a
vote's transaction at ~10 ms, ~4-6 ms of it the fsync, so 50 votes arriving at once took at least
half a second for the last (issue 30, item 7). Here one writer thread takes every vote waiting,
runs each in a savepoint of one transaction (a refused vote rolls back only its own), commits
once, and only then answers each: an acknowledged vote is as durable as before.
"""
from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from server import services as svc
from server.db import Database
from server.errors import ServiceError
from server.models import Participant

log = logging.getLogger("prefnav.votes")

#: The most votes one transaction takes: the lock is held for about 1-2 ms per vote.
MAX_BATCH = 64


@dataclass
class _Ballot:
    participant: Participant | None
    query_id: int
    choice: str | None
    request_id: str | None
    kind: str = "vote"  #: or "shown": stamp the pair's first showing (GET /api/me/next)
    done: threading.Event = field(default_factory=threading.Event)
    result: dict | None = None
    error: BaseException | None = None
    queued_at: float = field(default_factory=time.perf_counter)
    timing: list | None = None  #: where the phases go (``server.timing``'s list of a request)
    settled: Callable[[], object] | None = None  #: called (from the writer's thread) once ``result`` or ``error`` is set


#: The phases of a ballot's wait, as ``Server-Timing`` names them: ``vote-queue`` until its batch
#: began, ``vote-lock`` for the database's write lock (SQLite's BEGIN IMMEDIATE; PostgreSQL's
#: BEGIN takes none, and the wait for a study's row lock is in the next), ``vote-sql`` the whole
#: batch's statements, ``vote-commit`` the COMMIT (and its fsync); ``vote-batch`` says how many
#: ballots it shared them with.
PHASES = ("vote-queue", "vote-lock", "vote-sql", "vote-commit")


class VoteWriter:
    """``cast(participant, query_id, choice, request_id)`` blocks until the vote is committed (or
    refused) and returns what ``POST /api/me/votes`` answers; ``stamp_shown(query_id)`` blocks
    until a pair's first showing is committed; ``on_commit`` runs after each committed batch (the
    worker's wake-up)."""

    def __init__(self, db: Database, on_commit=lambda: None, max_batch: int = MAX_BATCH):
        self.db, self.on_commit, self.max_batch = db, on_commit, max_batch
        self._queue: queue.Queue[_Ballot | None] = queue.Queue()
        self._thread: threading.Thread | None = None  # started by the first vote
        self._starting = threading.Lock()
        self.batches = 0  #: committed transactions (tests read it)

    def cast(self, participant: Participant, query_id: int, choice: str, request_id: str,
             timing: list | None = None) -> dict:
        """``timing``: a list that gets the vote's :data:`PHASES` as ``(name, ms, desc)``."""
        return self._submit(_Ballot(participant, query_id, choice, request_id, timing=timing))

    async def cast_async(self, participant: Participant, query_id: int, choice: str, request_id: str,
                         timing: list | None = None) -> dict:
        """:meth:`cast` for the event loop: the same vote, awaited instead of holding a thread.
        Why: a vote route that blocks runs in the request thread pool, and every hand-over
        between the loop, that pool and the writer waits for the interpreter; at 50 votes at
        once those waits were most of a vote's time (``Server-Timing``: the writer's phases
        were under half of the app's share)."""
        return await self._submit_async(_Ballot(participant, query_id, choice, request_id, timing=timing))

    async def stamp_shown_async(self, query_id: int, timing: list | None = None) -> None:
        """:meth:`stamp_shown` for the event loop."""
        await self._submit_async(_Ballot(None, query_id, None, None, kind="shown", timing=timing))

    async def _submit_async(self, ballot: _Ballot) -> dict | None:
        loop = asyncio.get_running_loop()
        answered = loop.create_future()

        def wake(fut=answered) -> None:
            if not fut.done():  # the request may have been cancelled (its client left)
                fut.set_result(None)

        ballot.settled = lambda: loop.call_soon_threadsafe(wake)
        self._enqueue(ballot)
        await answered
        if ballot.error is not None:
            raise ballot.error
        return ballot.result

    def stamp_shown(self, query_id: int, timing: list | None = None) -> None:
        """Record a pair's first showing, committed with the votes and stamps around it: 50
        participants fetching their next pairs at once had queued 50 commits, each an fsync, in
        front of every vote (``Server-Timing`` put ~95 % of a vote's latency inside the app)."""
        self._submit(_Ballot(None, query_id, None, None, kind="shown", timing=timing))

    def _enqueue(self, ballot: _Ballot) -> None:
        with self._starting:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="prefnav-votes", daemon=True)
                self._thread.start()
        self._queue.put(ballot)

    def _submit(self, ballot: _Ballot) -> dict | None:
        self._enqueue(ballot)
        ballot.done.wait()
        if ballot.error is not None:
            raise ballot.error
        return ballot.result

    def close(self) -> None:
        """Writes what is queued, then stops the thread."""
        with self._starting:
            if self._thread is not None:
                self._queue.put(None)
                self._thread.join(timeout=30)
                self._thread = None

    def _run(self) -> None:
        while True:
            first = self._queue.get()
            if first is None:
                return
            batch = [first]
            while len(batch) < self.max_batch:
                try:
                    nxt = self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._queue.put(None)  # stop after this batch
                    break
                batch.append(nxt)
            self._write(batch)

    def _write(self, batch: list[_Ballot]) -> None:
        """The batch in one transaction, each ballot answered as if written alone in its order."""
        began = time.perf_counter()
        locked = written = began
        try:
            with self.db.session() as s:
                s.connection()  # BEGIN (IMMEDIATE on SQLite): waits for the write lock
                locked = time.perf_counter()
                votes = [b for b in batch if b.kind == "vote"]
                svc.lock_studies(s, {b.participant.study_id for b in votes})  # before any query row
                first_shown = _stamps_first(batch)
                if first_shown:  # one UPDATE for them, then the votes' queries load stamped
                    svc.mark_shown(s, *first_shown)
                svc.prepare_votes(s, {b.query_id for b in votes}, {(b.participant.id, b.request_id) for b in votes})
                cast = []
                for b in batch:
                    if b.kind == "shown":
                        if b.query_id not in first_shown:
                            svc.mark_shown(s, b.query_id)
                        continue
                    try:
                        # A refused vote has written nothing (cast_vote refuses before it writes,
                        # or in the savepoint of its insert), so the others of the batch stand.
                        cast.append((b, *svc.cast_vote(s, b.participant, b.query_id, b.choice, b.request_id)))
                    except ServiceError as exc:
                        b.error = exc
                s.flush()  # the votes cast_vote added unflushed: one INSERT, and their ids
                for b, vote, replayed in cast:
                    b.result = {"vote_id": vote.id, "query_id": vote.query_id, "choice": vote.choice,
                                "replayed": replayed, "created_at": vote.created_at}
                written = time.perf_counter()
        except BaseException as exc:  # noqa: BLE001 - the commit failed: no vote of the batch is acknowledged
            log.exception("a batch of %d votes could not be committed", len(batch))
            for b in batch:  # refusals too: one may rest on a vote of the batch that is now undone
                b.result, b.error = None, exc
        else:
            self.batches += 1
            try:
                self.on_commit()
            except Exception:  # noqa: BLE001 - a failed wake-up must not lose an answer
                log.exception("on_commit failed")
        finally:
            committed = time.perf_counter()
            for b in batch:
                if b.timing is not None:
                    ms = [1000 * (t1 - t0) for t0, t1 in ((b.queued_at, began), (began, locked),
                                                          (locked, written), (written, committed))]
                    b.timing.extend([*zip(PHASES, ms, [None] * 4), ("vote-batch", None, str(len(batch)))])
                b.done.set()
                if b.settled is not None:
                    try:
                        b.settled()
                    except RuntimeError:  # the event loop is closed: nobody is waiting any more
                        pass


def _stamps_first(batch: list[_Ballot]) -> set[int]:
    """The first showings that can be stamped before any vote of the batch without changing an
    answer: all but those of a pair a vote earlier in the batch named (that vote must still find
    the pair unshown, and be refused, as it would have been alone)."""
    voted_before, first = set(), set()
    for b in batch:
        if b.kind == "vote":
            voted_before.add(b.query_id)
        elif b.query_id not in voted_before:
            first.add(b.query_id)
    return first
