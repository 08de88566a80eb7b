"""SQLAlchemy 2.0 typed models: the database is the single source of truth of every study."""
from __future__ import annotations

from datetime import datetime, timezone

from sqlalchemy import (JSON, BigInteger, Boolean, DateTime, Float, ForeignKey, Index, Integer, LargeBinary, String, Text,
                        UniqueConstraint)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


#: Env seeds grow with the study seed (``server.worker.env_seed``) past 32 bits; SQLite's
#: INTEGER already holds 64 (migration 0002 widens the column on other databases only).
EnvSeed = BigInteger().with_variant(Integer(), "sqlite")


def utcnow() -> datetime:
    return datetime.now(timezone.utc)


def as_utc(t: datetime) -> datetime:
    """``t`` in UTC. SQLite keeps no time zone: a time read back is naive, though it was stored
    in UTC; PostgreSQL gives it in the session's zone."""
    return t.astimezone(timezone.utc) if t.tzinfo else t.replace(tzinfo=timezone.utc)


class Base(DeclarativeBase):
    pass


class AppSecret(Base):
    """Server-wide secrets (the generated admin token's hash)."""

    __tablename__ = "app_secret"
    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(String(256))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Study(Base):
    __tablename__ = "study"
    __table_args__ = (Index("ix_study_join_token_hash", "join_token_hash", unique=True),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200))
    state: Mapped[str] = mapped_column(String(32), default="draft")
    iteration: Mapped[int] = mapped_column(Integer, default=0)  #: the iteration collecting or last collected
    prepared: Mapped[int] = mapped_column(Integer, default=0)  #: the last iteration whose queries are rendered
    settings: Mapped[dict] = mapped_column(JSON)
    w_best: Mapped[list | None] = mapped_column(JSON, nullable=True)
    #: SHA-256 of the public recruitment link's token (migration 0007; studies with ``recruitment``)
    join_token_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)

    participants: Mapped[list["Participant"]] = relationship(back_populates="study", order_by="Participant.position")


class Participant(Base):
    __tablename__ = "participant"
    __table_args__ = (UniqueConstraint("study_id", "name"),
                      Index("ix_participant_external_id", "study_id", "external_id_hash", unique=True))
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    name: Mapped[str] = mapped_column(String(100))
    position: Mapped[int] = mapped_column(Integer)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True, index=True)
    #: SHA-256 of the study id and the external id that claimed this slot by the recruitment link (0007)
    external_id_hash: Mapped[str | None] = mapped_column(String(64), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)

    study: Mapped[Study] = relationship(back_populates="participants")


class Trajectory(Base):
    __tablename__ = "trajectory"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    w: Mapped[list] = mapped_column(JSON)
    env_seed: Mapped[int] = mapped_column(EnvSeed)
    controller: Mapped[str] = mapped_column(String(64))
    data: Mapped[bytes] = mapped_column(LargeBinary)  #: sim.trajectory file format
    #: The side a participant's browser gets (``server.render.stored_side``), stored by the worker
    #: with ``data`` so that ``GET /api/me/next`` sends it instead of decoding ``data`` at each
    #: request (migration 0008), gzip-ready since 0009 (``server.gzip_parts``; 0008's zlib format
    #: is still read); None in rows rendered before 0008. Loaded only where asked for.
    payload: Mapped[bytes | None] = mapped_column(LargeBinary, nullable=True, deferred=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Query(Base):
    """One pair shown to one participant. ``w1``/``w2`` as the optimizer proposed them;
    ``first_is_a`` says whether w1 is shown as side A (randomised, recorded)."""

    __tablename__ = "query"
    __table_args__ = (UniqueConstraint("study_id", "kind", "iteration", "index"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(16))  #: optimize | validation
    iteration: Mapped[int] = mapped_column(Integer)
    index: Mapped[int] = mapped_column(Integer)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id", ondelete="CASCADE"), index=True)
    w1: Mapped[list] = mapped_column(JSON)
    w2: Mapped[list] = mapped_column(JSON)
    first_is_a: Mapped[bool] = mapped_column(Boolean)
    env_seed: Mapped[int] = mapped_column(EnvSeed)
    traj1_id: Mapped[int] = mapped_column(ForeignKey("trajectory.id"))
    traj2_id: Mapped[int] = mapped_column(ForeignKey("trajectory.id"))
    shown_at: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    #: None: a pair of the optimiser; "repeat": an earlier pair (``repeat_of``) again, sides
    #: swapped; "attention": an attention check. Only role None enters the utility net. Never
    #: in a participant's payload.
    role: Mapped[str | None] = mapped_column(String(16), nullable=True)
    repeat_of: Mapped[int | None] = mapped_column(ForeignKey("query.id", ondelete="SET NULL", name="fk_query_repeat_of"),
                                                  nullable=True)

    participant: Mapped[Participant] = relationship()
    vote: Mapped["Vote | None"] = relationship(back_populates="query", uselist=False)


class Vote(Base):
    __tablename__ = "vote"
    __table_args__ = (UniqueConstraint("participant_id", "request_id"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    query_id: Mapped[int] = mapped_column(ForeignKey("query.id", ondelete="CASCADE"), unique=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id", ondelete="CASCADE"), index=True)
    #: A | B as the participant saw them, or ``equal`` ("about equal", studies with ``allow_equal``)
    choice: Mapped[str] = mapped_column(String(8))
    request_id: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)

    query: Mapped[Query] = relationship(back_populates="vote")


class OptimizerState(Base):
    """The Algorithm 2 driver's whole state after iteration ``iteration`` (0: before any data)."""

    __tablename__ = "optimizer_state"
    __table_args__ = (UniqueConstraint("study_id", "iteration"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    iteration: Mapped[int] = mapped_column(Integer)
    state: Mapped[bytes] = mapped_column(LargeBinary)
    best_w: Mapped[list] = mapped_column(JSON)
    best_mu: Mapped[float | None] = mapped_column(Float, nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)


class Job(Base):
    """Background work (render an iteration, retrain, render validation); retried, never silent."""

    __tablename__ = "job"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    kind: Mapped[str] = mapped_column(String(32))  #: prepare | train | validation
    iteration: Mapped[int] = mapped_column(Integer)
    status: Mapped[str] = mapped_column(String(16), default="pending", index=True)  #: pending|running|done|failed
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    #: a failed attempt's retry delay: the next attempt starts no earlier (None: at once)
    not_before: Mapped[datetime | None] = mapped_column(DateTime(timezone=True), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow, onupdate=utcnow)


class ParticipantExclusion(Base):
    """One change of a participant's standing in training (migration 0006), never edited: from
    ``created_at`` on their votes are left out of D_preference (``excluded``) or taken again."""
    __tablename__ = "participant_exclusion"
    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    study_id: Mapped[int] = mapped_column(ForeignKey("study.id", ondelete="CASCADE"), index=True)
    participant_id: Mapped[int] = mapped_column(ForeignKey("participant.id", ondelete="CASCADE"))
    excluded: Mapped[bool] = mapped_column(Boolean)
    reason: Mapped[str | None] = mapped_column(String(500), nullable=True)
    created_at: Mapped[datetime] = mapped_column(DateTime(timezone=True), default=utcnow)

    participant: Mapped[Participant] = relationship()
