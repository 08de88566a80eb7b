"""Group commit of votes: one transaction, and one fsync, for all the votes that arrive together.

Why: every vote is a write transaction behind the database's one write lock, and on SQLite with
``synchronous=FULL`` each commit waits for an fsync. ``benchmarks/vote_breakdown.py`` measured a
vote's transaction at ~10 ms, ~4-6 ms of it the fsync, so 50 votes arriving at once took at least
half a second for the last (issue 30, item 7). Here one writer thread takes every vote waiting,
runs each in a savepoint of one transaction (a refused vote rolls back only its own), commits
once, and only then answers each: an acknowledged vote is as durable as before.
"""
from __future__ import annotations

import logging
import queue
import threading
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

    def cast(self, participant: Participant, query_id: int, choice: str, request_id: str) -> dict:
        return self._submit(_Ballot(participant, query_id, choice, request_id))

    def stamp_shown(self, query_id: int) -> None:
        """Record a pair's first showing, committed with the votes and stamps around it: 50
        participants fetching their next pairs at once had queued 50 commits, each an fsync, in
        front of every vote (``Server-Timing`` put ~95 % of a vote's latency inside the app)."""
        self._submit(_Ballot(None, query_id, None, None, kind="shown"))

    def _submit(self, ballot: _Ballot) -> dict | None:
        with self._starting:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="prefnav-votes", daemon=True)
                self._thread.start()
        self._queue.put(ballot)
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
        try:
            with self.db.session() as s:
                for b in batch:
                    savepoint = s.begin_nested()
                    try:
                        if b.kind == "shown":
                            svc.mark_shown(s, b.query_id)
                            savepoint.commit()
                            continue
                        vote, replayed = svc.cast_vote(s, b.participant, b.query_id, b.choice, b.request_id)
                        savepoint.commit()
                        b.result = {"vote_id": vote.id, "query_id": vote.query_id, "choice": vote.choice,
                                    "replayed": replayed, "created_at": vote.created_at}
                    except ServiceError as exc:  # refused: this vote alone is undone
                        if savepoint.is_active:
                            savepoint.rollback()
                        b.error = exc
        except BaseException as exc:  # noqa: BLE001 - the commit failed: no vote of the batch is acknowledged
            log.exception("a batch of %d votes could not be committed", len(batch))
            for b in batch:
                if b.error is None:
                    b.result, b.error = None, exc
        else:
            self.batches += 1
            try:
                self.on_commit()
            except Exception:  # noqa: BLE001 - a failed wake-up must not lose an answer
                log.exception("on_commit failed")
        finally:
            for b in batch:
                b.done.set()
