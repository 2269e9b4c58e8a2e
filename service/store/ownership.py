"""Which ``zerocal serve`` process serves which robot: a lease per robot, renewed while alive.

Several services on one database share the robots: each robot is served by
the process whose lease on its ``robot_owners`` row has not passed. A process
claims every robot at each tick and renews its own; a robot whose owner died
is taken over once the lease has passed, or at once when the owner was a
process of this host that is gone (a service restarted after a crash). The claim is one short write
transaction (SQLite: ``BEGIN IMMEDIATE``; PostgreSQL: the row locked with
``FOR UPDATE``, or inserted), so two processes cannot both own a robot.
"""

from __future__ import annotations

import os
import secrets
import socket
from datetime import datetime, timedelta

from sqlalchemy import delete, insert, select, update
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError

from service.core.clock import Clock
from service.store.engine import SQLITE_BEGIN, unavailable_as_store_error
from service.store.models import RobotOwner
from service.store.processes import process_gone


def owner_name(label: str = "serve") -> str:
    """Return this process's owner name: label, pid, host and a random token."""
    return f"{label} pid {os.getpid()} on {socket.gethostname()} [{secrets.token_hex(8)}]"


def claim(engine: Engine, robot_id: int, owner: str, *, clock: Clock, lease_s: float) -> bool:
    """Take or renew ``robot_id`` for ``owner``; return whether ``owner`` serves it now."""
    now = clock()
    until = now + timedelta(seconds=lease_s)
    try:
        with unavailable_as_store_error(engine), engine.connect() as connection:
            if engine.dialect.name == "sqlite":
                connection.execution_options(**{SQLITE_BEGIN: "BEGIN IMMEDIATE"})
            with connection.begin():
                query = select(RobotOwner).where(RobotOwner.robot_id == robot_id)
                if engine.dialect.name == "postgresql":
                    query = query.with_for_update()
                row = connection.execute(query).first()
                if row is None:
                    connection.execute(
                        insert(RobotOwner).values(
                            robot_id=robot_id, owner=owner, taken_at=now, lease_until=until
                        )
                    )
                    return True
                if row.owner != owner and row.lease_until > now and not process_gone(row.owner):
                    return False  # another live process serves it (or one of another host)
                values: dict[str, object] = {"owner": owner, "lease_until": until}
                if row.owner != owner:
                    values["taken_at"] = now
                connection.execute(
                    update(RobotOwner).where(RobotOwner.robot_id == robot_id).values(**values)
                )
                return True
    except IntegrityError:  # two first claims at once (PostgreSQL): the other one won
        return False


def owner_of(engine: Engine, robot_id: int) -> tuple[str, datetime] | None:
    """Return who serves ``robot_id`` and until when, or None."""
    with unavailable_as_store_error(engine), engine.connect() as connection:
        row = connection.execute(
            select(RobotOwner.owner, RobotOwner.lease_until).where(RobotOwner.robot_id == robot_id)
        ).first()
    return None if row is None else (row.owner, row.lease_until)


def release(engine: Engine, owner: str) -> int:
    """Give up every robot ``owner`` serves (at a graceful stop); return how many."""
    with unavailable_as_store_error(engine), engine.begin() as connection:
        result = connection.execute(delete(RobotOwner).where(RobotOwner.owner == owner))
    return int(result.rowcount or 0)
