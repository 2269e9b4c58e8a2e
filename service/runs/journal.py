"""How a run is written to the store, one short transaction a step, so a crash loses nothing.

A run starts from its robot resolved once (:func:`run_robot`: the stored
record, its setup and its config), which every step is handed: none looks the
robot up again.

A run's life in the store: it is created ``running`` (phase ``planning``); each
phase it enters is committed before the work of that phase starts; each
contact is committed as it is measured; its end (state, reason, cell time) is
committed with the candidate version and the registry move in one
transaction. A process killed at any instant therefore leaves a run that is
``running`` in a known phase with the contacts measured so far, and either no
candidate or a complete one: never half a version, never an active pointer
to a missing version. :func:`abort_interrupted` finds those runs at the next
start (their robot no longer held by a live process) and marks them
``aborted`` with "process ended during <phase>".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta

import numpy as np
from sqlalchemy import select
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from service.config.robot import RobotConfig
from service.core.clock import Clock
from service.drivers.connect import load_stored_setup
from service.store import registry
from service.store.locks import holder_alive, lock_status
from service.store.models import Contact, ContactRole, Requester, Run, RunKind, RunState
from service.store.registry import StoredRobot

REASON_LENGTH = 2000  # a failure's reason is kept to this many characters


@dataclass(frozen=True)
class Request:
    """Who asks for a run and why: ``by`` scheduler/operator/api, ``who`` their name.

    ``serves``: the planned run (a forced request) the run serves, if any.
    """

    by: Requester
    who: str
    reason: str
    serves: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.by, Requester):
            raise ValueError(f"Request.by must be a Requester, got {self.by!r}")
        for name in ("who", "reason"):
            if not getattr(self, name).strip():
                raise ValueError(f"Request.{name} must not be empty")


@dataclass(frozen=True, kw_only=True, eq=False)
class RunRobot:
    """The robot a run works on, resolved once at the run's start and handed to every step.

    ``stored`` is its record as the registry keeps it (id, name, setup text
    and sha256, driver, thresholds), ``setup`` the cell setup parsed from it,
    ``config`` its settings read from its thresholds.
    """

    stored: StoredRobot
    setup: CellSetup
    config: RobotConfig

    @property
    def id(self) -> int:
        """Return the robot's id in the store."""
        return self.stored.id

    @property
    def name(self) -> str:
        """Return the robot's name."""
        return self.stored.name


def run_robot(session: Session, name: str) -> RunRobot:
    """Return the robot called ``name`` as a run needs it, looked up once.

    Raises :class:`~service.store.registry.UnknownRobot`, or the setup's or
    the config's error naming the robot.
    """
    row = registry.robot_row(session, name)
    return RunRobot(
        stored=registry.stored_robot(row),
        setup=load_stored_setup(row),
        config=RobotConfig.from_thresholds(row.thresholds, f"robot {row.name!r} config"),
    )


def begin_run(
    sessions: sessionmaker[Session],
    robot_id: int,
    kind: RunKind,
    request: Request,
    *,
    clock: Clock,
    solve_config: dict | None = None,
) -> int:
    """Create the run ``running`` in phase ``planning``; return its id (committed)."""
    now = clock()
    with sessions.begin() as session:
        run = Run(
            robot_id=robot_id,
            kind=kind.value,
            requested_by=request.by.value,
            requester=request.who,
            reason=request.reason,
            state=RunState.RUNNING.value,
            state_reason=None,
            created_at=now,
            started_at=now,
            ended_at=None,
            cell_time_s=None,
            phase="planning",
            solve_config=solve_config,
            serves_run_id=request.serves,
        )
        session.add(run)
        session.flush()
        return run.id


def enter_phase(sessions: sessionmaker[Session], run_id: int, phase: str) -> None:
    """Commit that run ``run_id`` is now in ``phase``."""
    with sessions.begin() as session:
        session.get_one(Run, run_id).phase = phase


def end_run(
    session: Session,
    run_id: int,
    state: RunState,
    reason: str,
    *,
    clock: Clock,
    cell_time_s: float | None,
) -> None:
    """Set the run's end in ``session`` (the caller commits, with the version if any)."""
    run = session.get_one(Run, run_id)
    run.state = state.value
    run.state_reason = reason[:REASON_LENGTH]
    run.ended_at = clock()
    if cell_time_s is not None and np.isfinite(cell_time_s):
        run.cell_time_s = float(cell_time_s)


def end_run_now(
    sessions: sessionmaker[Session],
    run_id: int,
    state: RunState,
    reason: str,
    *,
    clock: Clock,
    cell_time_s: float | None = None,
) -> None:
    """Commit the run's end on its own (a failure, an interruption, a check)."""
    with sessions.begin() as session:
        end_run(session, run_id, state, reason, clock=clock, cell_time_s=cell_time_s)


class ContactWriter:
    """Commits each contact of a run as it is measured, numbered in the run from 0.

    ``role_of(index)`` gives each contact's role (fit, held out, check);
    ``residual_of(plate, q_read)`` its signed distance [m] with the version
    active at the time, or None.
    """

    def __init__(
        self,
        sessions: sessionmaker[Session],
        run_id: int,
        *,
        started: datetime,
        role_of: Callable[[int], ContactRole],
        residual_of: Callable[[int, np.ndarray], float | None] | None = None,
    ) -> None:
        self._sessions, self._run_id, self._started = sessions, run_id, started
        self._role_of, self._residual_of = role_of, residual_of
        self.count = 0

    def add(self, plate: int, plate_name: str, q_read: np.ndarray, wrench: np.ndarray, t: float):
        """Commit one contact: plate, readings [rad], wrench [N, N m], robot clock [s]."""
        residual = None if self._residual_of is None else self._residual_of(plate, q_read)
        contact = Contact(
            run_id=self._run_id,
            index_in_run=self.count,
            plate=plate_name,
            robot_time=self._started + timedelta(seconds=float(t)),
            role=self._role_of(self.count).value,
            residual_m=None if residual is None else float(residual),
            **{f"q{j + 1}": float(q_read[j]) for j in range(6)},
            **{
                name: float(wrench[j])
                for j, name in enumerate(("fx", "fy", "fz", "tx", "ty", "tz"))
            },
        )
        with self._sessions.begin() as session:
            session.add(contact)
        self.count += 1


def stored_samples(
    session: Session, run_id: int, plate_names: Sequence[str], roles: Sequence[ContactRole]
) -> tuple[ContactSamples, np.ndarray]:
    """Return a run's stored contacts of the given roles as samples, and their ids.

    What a solve reads: the contacts exactly as the store keeps them, so a
    re-solve of a version from the store gives the same offsets.
    """
    rows = session.scalars(
        select(Contact)
        .where(Contact.run_id == run_id, Contact.role.in_([r.value for r in roles]))
        .order_by(Contact.index_in_run)
    ).all()
    index = {name: k for k, name in enumerate(plate_names)}
    q = np.array([[c.q1, c.q2, c.q3, c.q4, c.q5, c.q6] for c in rows], dtype=float).reshape(-1, 6)
    wrench = np.array([[c.fx, c.fy, c.fz, c.tx, c.ty, c.tz] for c in rows], dtype=float).reshape(
        -1, 6
    )
    times = tuple(c.robot_time for c in rows)
    samples = ContactSamples(
        plate_index=np.array([index[c.plate] for c in rows], dtype=int),
        q_read=q,
        wrench=wrench,
        times=times if all(t is not None for t in times) else None,  # type: ignore[arg-type]
    )
    return samples, np.array([c.id for c in rows], dtype=np.int64)


def abort_interrupted(engine: Engine, *, clock: Clock) -> list[int]:
    """Mark ``aborted`` every running run whose robot no live process holds; return their ids.

    The reason names the phase the run was in ("process ended during probing").
    Its contacts stay; the active version is whatever it was (a version is
    written in one transaction with the run's end, so an interrupted run has
    none). A run whose holder is alive (another process running it) is left.
    """
    sessions = sessionmaker(engine)
    with sessions() as session:
        running = session.execute(
            select(Run.id, Run.robot_id).where(Run.state == RunState.RUNNING.value)
        ).all()
    aborted: list[int] = []
    for run_id, robot_id in running:
        lock = lock_status(engine, robot_id)
        held_by_it = lock is not None and lock.run_id in (None, run_id)
        if held_by_it and holder_alive(engine, robot_id, clock=clock):
            continue  # alive: its process is running it now
        with sessions.begin() as session:
            run = session.get_one(Run, run_id, with_for_update=True)
            if run.state != RunState.RUNNING.value:
                continue  # ended meanwhile
            end_run(
                session,
                run_id,
                RunState.ABORTED,
                f"process ended during {run.phase or 'an unknown phase'}",
                clock=clock,
                cell_time_s=None,
            )
            aborted.append(run_id)
    return aborted
