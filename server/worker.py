"""Background jobs: render an iteration's pairs, retrain the utility net, render validation.

One worker thread claims pending jobs from the database (the source of truth), so a restart
resumes whatever was pending or running. One worker per database (other server processes
run with ``PREFNAV_RUN_WORKER=false``): at its start it queues again every job marked running,
whose attempt the last process took with it. An attempt whose end the database refused to
record is queued again at the next poll. Each job writes its results in
one final transaction and first checks what an earlier, interrupted attempt already stored,
so running a job twice is harmless. Failures are recorded on the job and retried up to
``job_attempts`` times; after that the job is ``failed`` and the study status shows why.
"""
from __future__ import annotations

import io
import logging
import math
import random
import threading
import time
import traceback
from datetime import timedelta

import numpy as np
import torch
from sqlalchemy import select, update

from server import attention
from server.db import Database
from server.models import Job, OptimizerState, Participant, Query, Study, Trajectory, as_utc, utcnow
from server.render import Renderer, is_stored_side, stored_side
from server.services import (OPTIMIZE, VALIDATION, has_validation, load_optimizer, optimizer_config,
                             training_preferences)
from sim import params as P

log = logging.getLogger("prefnav.worker")

#: Which side of a pair is shown as A, and which of its trajectories is stored (and numbered)
#: first. Not from the study seed: the seed is 0 unless set and the code is public, so a
#: seeded draw would tell a participant which side is w1 (the validation's w_best) as surely as
#: the smaller trajectory id did when w1 was always stored first.
_blind = random.SystemRandom()


#: The longest wait before a failed job's next attempt, whatever ``retry_delay_s`` and the count.
MAX_RETRY_WAIT_S = 300.0
#: Room for each iteration's queries: up to 100 participants x 20 pairs (``server.schemas``).
#: With 1000, iteration k's query 1000 + i had iteration k+1's query i's seed.
ROUND_STRIDE = 2000
#: Attention checks' env seeds: ``ATTENTION_BASE + iteration * ROUND_STRIDE + j``, between the
#: optimisation rounds' (< 102,000) and the validation's (>= 500,000).
ATTENTION_BASE = 300_000


def env_seed(study: Study, kind: str, iteration: int, index: int) -> int:
    """Deterministic, distinct env seed per query (validation: a fresh one per judgement).

    Distinct within a study for every setting the API accepts: optimisation rounds take
    ``iteration * ROUND_STRIDE + index`` < 102,000 (50 iterations), the validation round
    500,000 + up to 102,000 + 5,000 judgements, all below the 1,000,003 between two study seeds."""
    base = int(study.settings.get("seed", 0)) * 1_000_003
    return base + (500_000 if kind == VALIDATION else 0) + iteration * ROUND_STRIDE + index


def _encoded(t1: bytes, t2: bytes, p1: bytes | None = None, p2: bytes | None = None) -> dict:
    """A pair's two trajectory files and their participant sides (``trajectory.payload``; a
    side not given is built from its file), as ``_store_queries`` takes them: encoded before
    the write transaction that stores them, which votes wait for. A repeat takes its pair's
    sides as stored, unless they are none or in migration 0008's format (not gzip-ready)."""
    return {"t1": t1, "t2": t2, "p1": p1 if is_stored_side(p1) else stored_side(t1),
            "p2": p2 if is_stored_side(p2) else stored_side(t2)}


def _serialise(opt) -> bytes:
    buf = io.BytesIO()
    torch.save(opt.state_dict(), buf)
    return buf.getvalue()


class Worker:
    def __init__(self, db: Database, renderer: Renderer, attempts: int = 3, poll_s: float = 1.0,
                 retry_delay_s: float = 0.0):
        self.db, self.renderer, self.max_attempts, self.poll_s = db, renderer, attempts, poll_s
        self.retry_delay_s = retry_delay_s
        self.clock = utcnow  # what "now" is to the retry delay (tests move it)
        #: Jobs whose attempt ended here but could not be recorded (the database refused the
        #: write): still marked running, they are queued again at the next poll.
        self._unclosed: set[int] = set()
        self.wake = threading.Event()
        self.stop = threading.Event()
        self.thread: threading.Thread | None = None

    # ------------------------------------------------------------ loop

    def start(self) -> None:
        self.start_reset()
        self.thread = threading.Thread(target=self._loop, name="prefnav-worker", daemon=True)
        self.thread.start()

    def start_reset(self) -> None:
        """A job that was running when the last process died runs again, at once."""
        with self.db.session() as s:
            s.execute(update(Job).where(Job.status == "running").values(status="pending", not_before=None))

    def shutdown(self) -> None:
        self.stop.set()
        self.wake.set()
        if self.thread:
            self.thread.join(timeout=30)

    def notify(self) -> None:
        self.wake.set()

    def _loop(self) -> None:
        while not self.stop.is_set():
            try:
                ran = self.run_one()
            except Exception:  # noqa: BLE001 - the loop must survive anything
                log.exception("worker loop error")
                ran = False
            if not ran:
                self.wake.wait(self.poll_s)
                self.wake.clear()

    def _due(self, job: Job) -> bool:
        """Whether a pending job may run now (its retry delay, if its last attempt failed, is over)."""
        return job.not_before is None or self.clock() >= as_utc(job.not_before)

    def _retry_at(self, attempts: int):
        """When the next attempt may start after ``attempts`` attempts, the last failed:
        ``retry_delay_s`` later, doubled for each earlier failure, at most :data:`MAX_RETRY_WAIT_S`."""
        return self.clock() + timedelta(seconds=min(self.retry_delay_s * 2 ** (attempts - 1), MAX_RETRY_WAIT_S))

    def _claim(self) -> Job | None:
        if self._unclosed:
            with self.db.session() as s:
                s.execute(update(Job).where(Job.id.in_(self._unclosed), Job.status == "running")
                          .values(status="pending"))
            log.warning("job(s) %s: their last attempt could not be recorded; queued again", sorted(self._unclosed))
            self._unclosed.clear()
        # Most polls find nothing: look first without the write lock, which votes wait on.
        with self.db.read_session() as r:
            if not any(self._due(j) for j in r.scalars(select(Job).where(Job.status == "pending"))):
                return None
        with self.db.session() as s:
            job = next((j for j in s.scalars(select(Job).where(Job.status == "pending").order_by(Job.id))
                        if self._due(j)), None)
            if job is None:
                return None
            res = s.execute(update(Job).where(Job.id == job.id, Job.status == "pending")
                            .values(status="running", attempts=Job.attempts + 1, updated_at=utcnow(), not_before=None))
            if res.rowcount != 1:
                return None
            s.refresh(job)
            return job

    def run_one(self) -> bool:
        """Claim and run one job; returns whether there was one."""
        job = self._claim()
        if job is None:
            return False
        try:
            {"prepare": self._prepare, "train": self._train, "validation": self._validation}[job.kind](job)
            with self.db.session() as s:
                s.execute(update(Job).where(Job.id == job.id, Job.status == "running")
                          .values(status="done", progress=1.0, error=None))
        except Exception as exc:  # noqa: BLE001 - recorded on the job, shown in the status
            log.exception("job %s failed", job.id)
            final = job.attempts >= self.max_attempts
            try:
                with self.db.session() as s:
                    s.execute(update(Job).where(Job.id == job.id, Job.status == "running").values(
                        status="failed" if final else "pending", not_before=None if final else self._retry_at(job.attempts),
                        error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"[:4000]))
            except Exception:
                self._unclosed.add(job.id)
                raise
        return True

    def _progress(self, job_id: int, frac: float) -> None:
        with self.db.session() as s:
            s.execute(update(Job).where(Job.id == job_id).values(progress=float(frac)))

    # ------------------------------------------------------------ jobs

    def _render_queries(self, job: Job, study: Study, kind: str, iteration: int, pairs, participants) -> list[dict]:
        """Render every pair; return rows ready to insert (trajectories as bytes)."""
        controller = study.settings.get("controller")
        if controller and controller != self.renderer.kind:
            renderer = Renderer(controller, self.renderer.policy_path)
        else:
            renderer = self.renderer
        pairs = list(pairs)
        seeds = [env_seed(study, kind, iteration, idx) for idx in range(len(pairs))]
        rendered = renderer.render_pairs(study.settings["layout"], pairs, int(study.settings["agents"]),
                                         int(study.settings["steps"]), seeds,
                                         progress=lambda frac: self._progress(job.id, 0.2 + 0.8 * frac))
        rows = []
        # Encoded as each batch comes out: only the bytes of earlier batches are kept.
        for idx, ((w1, w2), (t1, t2), seed) in enumerate(zip(pairs, rendered, seeds)):
            rows.append({"index": idx, "w1": [float(x) for x in w1], "w2": [float(x) for x in w2], "seed": seed,
                         "first_is_a": _blind.random() < 0.5, "t1_first": _blind.random() < 0.5,
                         **_encoded(t1.to_bytes(), t2.to_bytes()),
                         "participant_id": participants[idx % len(participants)].id,
                         "controller": renderer.kind})
        return rows

    def _repeat_rows(self, s, study: Study, participants) -> list[dict]:
        """Repeats for the next round (``repeat_share``; ``shared_share``: other participants'
        pairs, likewise counted against the participant's own answered pairs): per participant, as many of their earlier
        ordinary, voted pairs as bring their repeats to round(share x those pairs), each not
        repeated before, drawn at random; the same two runs again (copied into new trajectory
        rows, so no id gives them away), the sides swapped."""
        share = float(study.settings.get("repeat_share") or 0.0)
        shared = float(study.settings.get("shared_share") or 0.0)
        if share <= 0 and shared <= 0:
            return []
        every = s.scalars(select(Query).where(Query.study_id == study.id, Query.kind == OPTIMIZE)).all()
        answered = [q for q in every if q.role is None and q.vote is not None]
        rows = []
        for p in participants:
            mine = [q for q in every if q.participant_id == p.id]
            originals = [q for q in answered if q.participant_id == p.id]
            repeats = {q.repeat_of for q in mine if q.role == "repeat"}
            own_done = {q.id for q in originals} & repeats
            others = [q for q in answered if q.participant_id != p.id]
            # (pool, how many more, swap the sides): own repeats swap; another's pair (shared_share,
            # for the agreement between participants) takes a fresh random side order.
            for pool, share_of, swap in ((originals, share, True), (others, shared, False)):
                if share_of <= 0:
                    continue
                done = own_done if swap else repeats - own_done
                want = int(math.floor(share_of * len(originals) + 0.5)) - len(done)
                fresh = [q for q in pool if q.id not in repeats]
                for q in _blind.sample(fresh, max(0, min(want, len(fresh)))):
                    t1, t2 = s.get(Trajectory, q.traj1_id), s.get(Trajectory, q.traj2_id)
                    rows.append({"w1": q.w1, "w2": q.w2, "seed": q.env_seed,
                                 "first_is_a": (not q.first_is_a) if swap else _blind.random() < 0.5,
                                 "t1_first": _blind.random() < 0.5,
                                 **_encoded(t1.data, t2.data, t1.payload, t2.payload),
                                 "participant_id": p.id, "controller": t1.controller, "role": "repeat",
                                 "repeat_of": q.id})
        return rows

    def _attention_rows(self, job: Job, study: Study, iteration: int, participants, rows: list[dict]) -> list[dict]:
        """Attention checks for a round (``attention_rate``; :mod:`server.attention`): per
        participant, as many as bring their checks to the rate of their pairs, each at the w of
        one of their pairs of this round (drawn at random), the clean run beside the same run
        frozen, rendered from a seed of its own like any pair."""
        rate = float(study.settings.get("attention_rate") or 0.0)
        if rate <= 0:
            return []
        with self.db.read_session() as s:
            every = s.scalars(select(Query).where(Query.study_id == study.id, Query.kind == OPTIMIZE,
                                                  Query.iteration < iteration)).all()
        plan = []  # (participant id, w)
        for p in participants:
            now = [r for r in rows if r["participant_id"] == p.id]
            ordinary = sum(q.participant_id == p.id and q.role != attention.ROLE for q in every) + len(now)
            checks = sum(q.participant_id == p.id and q.role == attention.ROLE for q in every)
            for _ in range(attention.checks_due(rate, ordinary, checks)):
                r = _blind.choice(now) if now else None
                w = (r["w1"] if _blind.random() < 0.5 else r["w2"]) if r else [float(x) for x in P.sample(
                    np.random.default_rng(_blind.getrandbits(32)), 1)[0]]
                plan.append((p.id, w))
        if not plan:
            return []
        controller = study.settings.get("controller")
        renderer = Renderer(controller, self.renderer.policy_path) if controller and controller != self.renderer.kind \
            else self.renderer
        seeds = [ATTENTION_BASE + env_seed(study, OPTIMIZE, iteration, j) for j in range(len(plan))]
        rendered = renderer.render_pairs(study.settings["layout"], [(w, w) for _, w in plan],
                                         int(study.settings["agents"]), int(study.settings["steps"]), seeds)
        out = []
        for (pid, w), (clean, _), seed in zip(plan, rendered, seeds):
            out.append({"w1": list(w), "w2": list(w), "seed": seed, "first_is_a": _blind.random() < 0.5,
                        "t1_first": _blind.random() < 0.5,
                        **_encoded(clean.to_bytes(), attention.frozen(clean).to_bytes()), "participant_id": pid,
                        "controller": renderer.kind, "role": attention.ROLE})
        return out

    @staticmethod
    def _mix(rows: list[dict], extra: list[dict]) -> list[dict]:
        """A round's pairs with its repeats (and checks) among them, in a random order: where a
        pair comes in a participant's round says nothing of what it is."""
        if not extra:
            return rows
        out = rows + extra
        _blind.shuffle(out)
        for i, r in enumerate(out):
            r["index"] = i
        return out

    def _store_queries(self, s, study_id: int, kind: str, iteration: int, rows: list[dict]) -> None:
        for r in rows:
            t1 = Trajectory(study_id=study_id, w=r["w1"], env_seed=r["seed"], controller=r["controller"], data=r["t1"],
                            payload=r["p1"])
            t2 = Trajectory(study_id=study_id, w=r["w2"], env_seed=r["seed"], controller=r["controller"], data=r["t2"],
                            payload=r["p2"])
            # The ids of one pair are consecutive: flushed one at a time, in a random order, the
            # smaller is w1's or w2's by chance.
            for t in ((t1, t2) if r["t1_first"] else (t2, t1)):
                s.add(t)
                s.flush()
            s.add(Query(study_id=study_id, kind=kind, iteration=iteration, index=r["index"],
                        participant_id=r["participant_id"], w1=r["w1"], w2=r["w2"], first_is_a=r["first_is_a"],
                        env_seed=r["seed"], traj1_id=t1.id, traj2_id=t2.id, role=r.get("role"),
                        repeat_of=r.get("repeat_of")))

    def _participants(self, s, study_id: int) -> list[Participant]:
        return s.scalars(select(Participant).where(Participant.study_id == study_id).order_by(Participant.position)).all()

    def _queries_exist(self, s, study_id: int, kind: str, iteration: int) -> bool:
        return s.scalars(select(Query.id).where(Query.study_id == study_id, Query.kind == kind,
                                                Query.iteration == iteration)).first() is not None

    def _prepare(self, job: Job) -> None:
        """Iteration 1: a fresh optimizer (state 0 stored), its uniform queries rendered."""
        from preference import PreferenceOptimizer

        with self.db.read_session() as s:  # loading state 0 under the write lock would stall votes
            study = s.get(Study, job.study_id)
            done_before = self._queries_exist(s, study.id, OPTIMIZE, 1)
            opt = None if done_before else load_optimizer(s, study, 0)[0]
            participants = self._participants(s, study.id)
        if done_before:
            with self.db.session() as s:
                st = s.get(Study, study.id)
                st.prepared = max(st.prepared, 1)
            return
        stored = opt is not None  # by an attempt that stopped before storing the queries
        if not stored:
            opt = PreferenceOptimizer(optimizer_config(study.settings, len(participants)), seed=int(study.settings.get("seed", 0)))
        rows = self._render_queries(job, study, OPTIMIZE, 1, opt.propose(), participants)
        rows = self._mix(rows, self._attention_rows(job, study, 1, participants, rows))
        state0 = None if stored else _serialise(opt)  # after propose(), as it was stored before
        with self.db.session() as s:
            if state0 is not None and s.scalar(select(OptimizerState.id).where(
                    OptimizerState.study_id == study.id, OptimizerState.iteration == 0)) is None:
                s.add(OptimizerState(study_id=study.id, iteration=0, state=state0, best_w=[], best_mu=None))
            self._store_queries(s, study.id, OPTIMIZE, 1, rows)
            st = s.get(Study, study.id)
            st.prepared = 1
            if st.settings.get("auto_advance") and st.state == "draft":
                st.iteration, st.state = 1, "collecting"

    def _train(self, job: Job) -> None:
        """Record iteration k's votes, advance (N_update steps), render iteration k+1."""
        k = job.iteration
        with self.db.read_session() as s:  # votes wait on the write lock; this only reads
            study = s.get(Study, job.study_id)
            opt, _ = load_optimizer(s, study, k)
            trained = opt is not None
            if not trained:
                opt, _ = load_optimizer(s, study, k - 1)
            prefs = training_preferences(s, study.id, k)
            participants = self._participants(s, study.id)
        if opt is None:
            raise RuntimeError(f"no optimizer state for iteration {k - 1}")
        if not trained:
            # D_preference rebuilt from the votes (server.services.training_preferences): an
            # excluded participant's earlier votes leave it, an included one's come back. The
            # net itself goes on from its last posterior (it is warm-started; n_update steps on
            # the rebuilt data then fit it).
            state = opt.state_dict()
            empty = np.empty((0, P.DIM))
            state["w_win"] = np.array([w for w, _ in prefs], dtype=float).reshape(-1, P.DIM) if prefs else empty
            state["w_lose"] = np.array([lo for _, lo in prefs], dtype=float).reshape(-1, P.DIM) if prefs else empty
            opt.load_state_dict(state)
            self._progress(job.id, 0.05)
            opt.advance()
            best = opt.best()
            mu, _ = opt.mean_std(best[None])
            with self.db.session() as s:
                s.add(OptimizerState(study_id=study.id, iteration=k, state=_serialise(opt),
                                     best_w=[float(x) for x in best], best_mu=float(mu[0])))
        total = int(study.settings["iterations"])
        rows = []
        if k < total:
            with self.db.read_session() as s:
                done_before = self._queries_exist(s, study.id, OPTIMIZE, k + 1)
            if not done_before:
                rows = self._render_queries(job, study, OPTIMIZE, k + 1, opt.propose(), participants)
                with self.db.read_session() as s:
                    extra = self._repeat_rows(s, study, participants)
                rows = self._mix(rows, extra + self._attention_rows(job, study, k + 1, participants, rows))
        with self.db.session() as s:
            st = s.get(Study, study.id)
            if rows:
                self._store_queries(s, st.id, OPTIMIZE, k + 1, rows)
            if k < total:
                st.prepared = k + 1
                auto = bool(st.settings.get("auto_advance"))
                if st.state == "training":
                    st.state, st.iteration = ("collecting", k + 1) if auto else ("ready", k)
            else:
                st.w_best = [float(x) for x in opt.best()]
                if st.state == "training":
                    # Without validation judgements there is nothing left to start.
                    st.state = "ready" if has_validation(st) else "done"

    def _validation(self, job: Job) -> None:
        """w_best against uniform w; w_best re-rendered with a fresh seed for every judgement."""
        with self.db.read_session() as s:
            study = s.get(Study, job.study_id)
            it = int(study.settings["iterations"]) + 1
            if self._queries_exist(s, study.id, VALIDATION, it):
                return
            participants = self._participants(s, study.id)
        n = len(participants) * int(study.settings["validation_per_participant"])
        rng = np.random.default_rng([int(study.settings.get("seed", 0)), 9_999])
        w_best = np.asarray(study.w_best, dtype=float)
        others = P.sample(rng, n)
        # Interleave so that each participant's judgements are spread over the random w.
        rows = self._render_queries(job, study, VALIDATION, it, [(w_best, o) for o in others], participants)
        with self.db.session() as s:
            self._store_queries(s, study.id, VALIDATION, it, rows)
