"""What the server stores: every trial and everything in it (SQLAlchemy 2 typed ORM, SQLite).

A trial row holds its request, its whole configuration, the code version and, when it ends,
its metrics (the object ``debride trial --json`` prints). Everything that happens in a trial is
an event row, committed as it happens, with its type and fields as JSON: detection sets and the
supervisor's decision on them, plans (compute time, iterations, who approved them and when),
jaw actions and pickup checks. Failures, attempts (the per-fragment time breakdown) and
contacts are written when the trial ends, from the sim's truth; people can add failure labels
and notes for trials with no truth. Times: ``t`` in trial seconds, ``*_at`` wall-clock UTC.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import JSON, ForeignKey, Index, MetaData, String, Text, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

# Named constraints, so that batch migrations on SQLite can find and change them.
NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

TRIAL_STATUSES = ("queued", "running", "done", "failed", "cancelled")


def utcnow() -> datetime:
    return datetime.now(UTC).replace(tzinfo=None)


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


class Trial(Base):
    """One trial: what was asked, how it was configured, where it stands, what it measured."""

    __tablename__ = "trials"

    id: Mapped[int] = mapped_column(primary_key=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    status: Mapped[str] = mapped_column(String(16), default="queued")
    arms: Mapped[int]
    fragments: Mapped[int]
    seed: Mapped[int]
    profile: Mapped[str] = mapped_column(String(32))
    supervision: Mapped[str] = mapped_column(String(24), default="auto")
    origin: Mapped[str] = mapped_column(String(24), default="api", server_default="api")  # api, cli, experiment
    pace: Mapped[float | None]  # sim time held to this multiple of real time; None: as fast as it runs
    manual_arms: Mapped[list[str]] = mapped_column(JSON, default=list, server_default="[]")  # by hand from the start
    overrides: Mapped[list[str]] = mapped_column(JSON, default=list)
    config: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    code_version: Mapped[str] = mapped_column(String(64), default="")
    progress: Mapped[float] = mapped_column(default=0.0)  # fragments removed / total, while it runs
    metrics: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    error: Mapped[str | None] = mapped_column(Text)
    recording: Mapped[str | None] = mapped_column(String(255))  # its MCAP, relative to the database's folder
    experiment: Mapped[str | None] = mapped_column(String(255), index=True)  # the sweep it belongs to, if any

    scene: Mapped[list[SceneFragment]] = relationship(back_populates="trial", cascade="all, delete-orphan")
    events: Mapped[list[EventRow]] = relationship(back_populates="trial", cascade="all, delete-orphan")


class SceneFragment(Base):
    """A fragment of the trial's true layout (sim truth): centre [m], yaw [rad], height, outline."""

    __tablename__ = "scene_fragments"
    __table_args__ = (UniqueConstraint("trial_id", "fragment"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"), index=True)
    fragment: Mapped[int]
    x: Mapped[float]
    y: Mapped[float]
    yaw: Mapped[float]
    height: Mapped[float]
    outline: Mapped[list[list[float]]] = mapped_column(JSON)  # (N, 2) in the fragment's frame [m]

    trial: Mapped[Trial] = relationship(back_populates="scene")


class EventRow(Base):
    """One event of a trial, in the order it happened: its type name and its fields."""

    __tablename__ = "events"
    __table_args__ = (UniqueConstraint("trial_id", "seq"), Index("ix_events_trial_kind", "trial_id", "kind"))

    id: Mapped[int] = mapped_column(primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"))
    seq: Mapped[int]  # 1, 2, ... within the trial
    t: Mapped[float]  # trial seconds
    kind: Mapped[str] = mapped_column(String(32))
    arm: Mapped[str | None] = mapped_column(String(8))
    payload: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    trial: Mapped[Trial] = relationship(back_populates="events")


class FailureRow(Base):
    """A failure mode observed: labelled by the sim's truth (``truth``) or by a person."""

    __tablename__ = "failures"

    id: Mapped[int] = mapped_column(primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"), index=True)
    t: Mapped[float | None]
    arm: Mapped[str] = mapped_column(String(8), default="")
    mode: Mapped[str] = mapped_column(String(32))
    fragment: Mapped[int] = mapped_column(default=-1)
    detail: Mapped[str] = mapped_column(Text, default="")
    source: Mapped[str] = mapped_column(String(16), default="truth")
    by: Mapped[str] = mapped_column(String(64), default="")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class AttemptRow(Base):
    """One attempt at one fragment and where its time went [s] (the per-fragment breakdown)."""

    __tablename__ = "attempts"

    id: Mapped[int] = mapped_column(primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"), index=True)
    arm: Mapped[str] = mapped_column(String(8))
    fragment_id: Mapped[int] = mapped_column(default=-1, server_default="-1")  # the true fragment it went for
    x: Mapped[float]
    y: Mapped[float]
    t_start: Mapped[float]
    t_end: Mapped[float | None]
    removed: Mapped[bool]
    stage: Mapped[str] = mapped_column(String(16))
    reason: Mapped[str] = mapped_column(Text, default="")
    replans: Mapped[int]
    perception_s: Mapped[float]
    planning_s: Mapped[float]
    movement_s: Mapped[float]
    waiting_s: Mapped[float]


class ContactRow(Base):
    """A collision episode (sim truth): bodies a and b touched from t_start to t_end, deepest [m]."""

    __tablename__ = "contacts"

    id: Mapped[int] = mapped_column(primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"), index=True)
    t_start: Mapped[float]
    t_end: Mapped[float | None]
    a: Mapped[str] = mapped_column(String(32))
    b: Mapped[str] = mapped_column(String(32))
    kind: Mapped[str] = mapped_column(String(16))
    depth_m: Mapped[float]
    # arm_arm, receptacle, surface_shaft_wrist, surface_jaws (collisions) or grasp_touch; None: stored before
    classification: Mapped[str | None] = mapped_column(String(24), default=None)


class NoteRow(Base):
    """A person's note on a trial."""

    __tablename__ = "notes"

    id: Mapped[int] = mapped_column(primary_key=True)
    trial_id: Mapped[int] = mapped_column(ForeignKey("trials.id", ondelete="CASCADE"), index=True)
    by: Mapped[str] = mapped_column(String(64), default="")
    text: Mapped[str] = mapped_column(Text)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
