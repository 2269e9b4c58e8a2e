"""The interfaces' tables: API tokens, what cell controllers report, the audit log, wake-ups.

Part of the store's models (:mod:`service.store.models` re-exports them);
revision 0008 creates them, 0011 the wake-up counter.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from sqlalchemy import BigInteger, ForeignKey, Index, String
from sqlalchemy.orm import Mapped, mapped_column

from service.store.model_base import HASH_LENGTH, NAME_LENGTH, Base, _one_of
from service.store.roles import TokenRole


class ApiToken(Base):
    """An API token: its name and role, and only the sha256 of the secret (shown once)."""

    __tablename__ = "api_tokens"
    __table_args__ = (_one_of("role", TokenRole),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(NAME_LENGTH), unique=True)
    role: Mapped[str] = mapped_column(String(16))
    secret_sha256: Mapped[str] = mapped_column(String(HASH_LENGTH), unique=True)
    created_at: Mapped[datetime]
    revoked_at: Mapped[datetime | None]


class ControllerEventKind(StrEnum):
    """What a cell controller reports of a robot (:data:`monitors.drift.EVENTS`, observations)."""

    COLLISION = "collision"
    PROTECTIVE_STOP = "protective_stop"
    POWER_CYCLE = "power_cycle"
    JOINT_REPLACED = "joint_replaced"
    OBSERVATION = "observation"  # an observed TCP error with its std


class ControllerEvent(Base):
    """An event or observation a cell controller reported, who reported it, what it led to.

    ``detail`` holds an observation's ``error_m`` and ``std_m`` and the filter's
    verdict (``nis``, ``knock_suspected``); ``request_run_id`` the check or
    calibration it requested, if any.
    """

    __tablename__ = "controller_events"
    __table_args__ = (
        _one_of("kind", ControllerEventKind),
        Index("ix_controller_events_robot_id_at", "robot_id", "at"),
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    robot_id: Mapped[int] = mapped_column(ForeignKey("robots.id", ondelete="RESTRICT"))
    kind: Mapped[str] = mapped_column(String(16))
    at: Mapped[datetime]  # when it happened (as reported)
    received_at: Mapped[datetime]
    reported_by: Mapped[str] = mapped_column(String(NAME_LENGTH))
    detail: Mapped[dict[str, Any]]
    request_run_id: Mapped[int | None] = mapped_column(ForeignKey("runs.id", ondelete="RESTRICT"))


class AuditEntry(Base):
    """One write through an interface: who (the token's name), what, on which robot, when."""

    __tablename__ = "audit_log"
    __table_args__ = (Index("ix_audit_log_at", "at"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[datetime]
    who: Mapped[str] = mapped_column(String(NAME_LENGTH))
    role: Mapped[str] = mapped_column(String(16))
    action: Mapped[str] = mapped_column(String(64))  # e.g. "PUT /robots/{name}/plan"
    robot: Mapped[str | None] = mapped_column(String(NAME_LENGTH))
    detail: Mapped[dict[str, Any]]


class StoreWake(Base):
    """One row: a counter every write that may change a decision bumps (on SQLite).

    SQLite has no NOTIFY: ``zerocal serve`` polls this counter each second to
    see another process's write (:class:`service.store.wake.Poller`).
    """

    __tablename__ = "store_wake"

    id: Mapped[int] = mapped_column(primary_key=True)
    counter: Mapped[int] = mapped_column(BigInteger)
