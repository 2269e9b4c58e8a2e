"""The offset-version registry on SQLite and PostgreSQL: versions, the active pointer, events."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from sqlalchemy import select, text
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from calibration.errors import SetupError
from service.store import registry
from service.store.models import EventKind, RobotRow, Run, VersionState
from service.store.registry import (
    DuplicateRobot,
    RegistryError,
    RobotRecord,
    UnknownRobot,
    VersionRecord,
)
from tests.support.paths import ROOT

CELL = ROOT / "examples" / "cell.toml"


class Ticks:
    """A clock that moves one second a call (aware UTC), so events have distinct times."""

    def __init__(self) -> None:
        self.now = datetime(2026, 12, 15, 12, 0, tzinfo=UTC)

    def __call__(self) -> datetime:
        self.now += timedelta(seconds=1)
        return self.now


@pytest.fixture
def session(migrated: Engine) -> Iterator[Session]:
    with Session(migrated) as s:
        yield s


def _add(session: Session, name: str = "arm", driver_override: str = "sim", **kw) -> RobotRecord:
    record = registry.add_robot(
        session,
        name=name,
        setup_path_or_text=CELL,
        driver=driver_override,
        who="op",
        clock=Ticks(),
        **kw,
    )
    session.commit()
    return record


def _candidate(session: Session, offsets, name: str = "arm") -> VersionRecord:
    covariance = np.diag(np.full(6, 1e-8))
    covariance[5, 5] = np.nan  # one offset the setup leaves unknown
    record = registry.add_candidate(
        session,
        name,
        offsets=np.asarray(offsets, dtype=float),
        covariance=covariance,
        observability={"sigma_min": 0.2},
        verdict={"ok": True, "reasons": []},
        residuals={"rms_m": 1e-4},
        run_id=None,
        software_version="zerocal test",
        who="solver",
        clock=Ticks(),
    )
    session.commit()
    return record


def test_version_zero_is_the_active_nominal_model(session: Session):
    robot = _add(session)
    assert robot.active.version == 0 and robot.active.active
    assert robot.active.state is VersionState.ACTIVE
    np.testing.assert_array_equal(robot.active.offsets, np.zeros(6))
    assert robot.active.created_at.tzinfo is not None and robot.created_at.utcoffset() == timedelta(
        0
    )
    assert robot.setup_toml == CELL.read_text(encoding="utf-8")
    assert registry.active_version(session, "arm").hash == robot.active.hash
    assert [e.kind for e in registry.events(session, "arm")] == [
        EventKind.CREATE,
        EventKind.ACTIVATE,
    ]


def test_a_prior_becomes_version_zero(session: Session):
    prior = np.array([0.001, -0.002, 0.0, 0.0, 0.003, 0.0])
    robot = _add(session, prior_offsets=prior)
    np.testing.assert_array_equal(robot.active.offsets, prior)


def test_activate_twice_then_rollback(session: Session):
    _add(session)
    first = _candidate(session, [0.001] * 6)
    second = _candidate(session, [0.002] * 6)
    assert (first.version, second.version) == (1, 2)
    assert first.state is VersionState.CANDIDATE and not first.active
    np.testing.assert_allclose(first.std[:5], 1e-4)
    assert np.isnan(first.std[5])
    clock = Ticks()
    registry.activate(session, "arm", 1, who="op", reason="good fit", clock=clock)
    session.commit()
    registry.activate(session, "arm", 2, who="op", reason="better fit", clock=clock)
    session.commit()
    states = {v.version: v.state for v in registry.versions(session, "arm")}
    assert states == {0: "superseded", 1: "superseded", 2: "active"}
    assert [v.version for v in registry.versions(session, "arm") if v.active] == [2]

    back = registry.rollback(session, "arm", who="op2", reason="plate moved", clock=clock)
    session.commit()
    assert back.version == 1 and back.active
    assert registry.active_version(session, "arm").version == 1
    moves = [
        (e.kind, e.version, e.who, e.reason)
        for e in registry.events(session, "arm")
        if e.kind != EventKind.CREATE or e.version > 0
    ]
    assert moves == [
        (EventKind.ACTIVATE, 0, "op", "version 0 of a new robot"),
        (EventKind.CREATE, 1, "solver", "candidate from a solve"),
        (EventKind.CREATE, 2, "solver", "candidate from a solve"),
        (EventKind.ACTIVATE, 1, "op", "good fit"),
        (EventKind.ACTIVATE, 2, "op", "better fit"),
        (EventKind.ROLLBACK, 1, "op2", "plate moved"),
    ]
    # A second rollback walks further back: to version 0.
    assert registry.rollback(session, "arm", who="op", reason="again", clock=clock).version == 0
    with pytest.raises(RegistryError, match="no earlier active version"):
        registry.rollback(session, "arm", who="op", reason="once more", clock=clock)


def test_a_direct_update_to_a_second_active_version_is_refused(session: Session):
    _add(session)
    _candidate(session, [0.001] * 6)
    with pytest.raises(IntegrityError, match=r"uq_offset_versions_one_active|UNIQUE"):
        session.execute(text("UPDATE offset_versions SET state = 'active' WHERE version = 1"))
    session.rollback()
    assert registry.active_version(session, "arm").version == 0


def test_a_duplicate_and_an_unknown_robot_are_named(session: Session):
    _add(session)
    with pytest.raises(DuplicateRobot, match=r"'arm'.*already in the store"):
        _add(session)
    session.rollback()
    with pytest.raises(UnknownRobot, match=r"'ghost'.*no robot of this name"):
        registry.active_version(session, "ghost")
    with pytest.raises(UnknownRobot, match="ghost"):
        _candidate(session, [0.0] * 6, name="ghost")


@pytest.mark.parametrize("reason", ["", "   "])
def test_an_empty_reason_is_refused(session: Session, reason: str):
    _add(session)
    _candidate(session, [0.001] * 6)
    for move in (registry.activate, registry.park, registry.reject):
        with pytest.raises(RegistryError, match="a reason must not be empty"):
            move(session, "arm", 1, who="op", reason=reason, clock=Ticks())
    with pytest.raises(RegistryError, match="a reason must not be empty"):
        registry.rollback(session, "arm", who="op", reason=reason, clock=Ticks())
    assert registry.versions(session, "arm")[1].state is VersionState.CANDIDATE


def test_impossible_moves_are_refused_naming_the_version(session: Session):
    _add(session)
    _candidate(session, [0.001] * 6)
    _candidate(session, [0.002] * 6)
    clock = Ticks()
    with pytest.raises(RegistryError, match="version 0 is already the active one"):
        registry.activate(session, "arm", 0, who="op", reason="r", clock=clock)
    with pytest.raises(RegistryError, match="no version 7"):
        registry.activate(session, "arm", 7, who="op", reason="r", clock=clock)
    registry.park(session, "arm", 1, who="gate", reason="jump 0.05 rad", clock=clock)
    registry.reject(session, "arm", 2, who="gate", reason="verdict not ok", clock=clock)
    session.commit()
    with pytest.raises(RegistryError, match="version 2 is rejected: activate is not allowed"):
        registry.activate(session, "arm", 2, who="op", reason="r", clock=clock)
    with pytest.raises(RegistryError, match="version 0 is active: park is not allowed"):
        registry.park(session, "arm", 0, who="op", reason="r", clock=clock)
    # The parked one can be activated by an operator with a reason.
    registry.activate(session, "arm", 1, who="op", reason="knock checked", clock=clock)
    session.commit()
    states = [v.state for v in registry.versions(session, "arm")]
    assert states == ["superseded", "active", "rejected"]


def test_identity_hash_is_stable_and_stored(session: Session):
    offsets = np.array([0.001, -0.002, 0.0005, 0.0, 0.0, -0.0])
    h = registry.identity_hash("ur5", "ab" * 32, offsets)
    assert h == registry.identity_hash("ur5", "ab" * 32, offsets.copy())
    assert h == registry.identity_hash("ur5", "ab" * 32, offsets + 1e-14)  # below the rounding
    nudged = offsets.copy()
    nudged[2] += 1e-9
    assert registry.identity_hash("ur5", "ab" * 32, nudged) != h
    assert registry.identity_hash("ur10", "ab" * 32, offsets) != h
    assert registry.identity_hash("ur5", "cd" * 32, offsets) != h

    robot = _add(session)
    candidate = _candidate(session, offsets)
    assert candidate.hash == registry.identity_hash("ur5", robot.setup_sha256, offsets)
    assert robot.active.hash == registry.identity_hash("ur5", robot.setup_sha256, np.zeros(6))
    assert [v.hash for v in registry.versions(session, "arm")] == [
        robot.active.hash,
        candidate.hash,
    ]


def test_a_setup_given_as_text_is_kept_as_given(session: Session):
    setup = CELL.read_text(encoding="utf-8") + "\n# a comment the hash must see\n"
    robot = registry.add_robot(
        session,
        name="arm",
        setup_path_or_text=setup,
        driver="ur",
        address="10.0.0.7",
        thresholds={"max_jump_rad": 0.01},
        who="op",
        clock=Ticks(),
    )
    session.commit()
    assert robot.setup_toml == setup and robot.address == "10.0.0.7"
    assert robot.thresholds == {"max_jump_rad": 0.01}
    assert robot.setup_sha256 != _add(session, "other").setup_sha256


def test_a_bad_setup_driver_or_prior_is_refused_and_nothing_is_stored(session: Session):
    with pytest.raises(SetupError, match=r"<setup text>.*\[probe\]"):
        registry.add_robot(
            session,
            name="arm",
            setup_path_or_text='[robot]\nmodel = "ur5"\n',
            driver="sim",
            who="op",
            clock=Ticks(),
        )
    with pytest.raises(RegistryError, match="unknown driver 'kuka'"):
        _add(session, driver_override="kuka")
    with pytest.raises(RegistryError, match="offsets must be 6 finite numbers"):
        _add(session, prior_offsets=[0.0] * 5)
    with pytest.raises(RegistryError, match="name longer than 200"):
        _add(session, name="a" * 201)
    for bad in ("a b", "../arm", "arm/1", "-arm", "arm?", "ärm"):
        with pytest.raises(RegistryError, match="a name is letters, digits"):
            _add(session, name=bad)
    with pytest.raises(UnknownRobot):
        registry.versions(session, "arm")


def test_a_record_cannot_be_changed(session: Session):
    robot = _add(session)
    with pytest.raises(ValueError, match="read-only"):
        robot.active.offsets[0] = 1.0
    with pytest.raises(AttributeError):
        robot.active.version = 3  # type: ignore[misc]


def test_a_move_the_caller_rolls_back_leaves_the_pointer_where_it_was(session: Session):
    _add(session)
    _candidate(session, [0.001] * 6)
    registry.activate(session, "arm", 1, who="op", reason="try", clock=Ticks())
    session.rollback()
    assert registry.active_version(session, "arm").version == 0
    assert [e.kind for e in registry.events(session, "arm")][-1] is EventKind.CREATE


def test_a_candidate_names_the_run_it_came_from(session: Session):
    _add(session)
    arm_id = session.scalar(select(RobotRow.id).where(RobotRow.name == "arm"))
    run = Run(
        robot_id=arm_id,
        kind="calibration",
        requested_by="operator",
        requester="op",
        reason="test",
        state="succeeded",
        created_at=Ticks()(),
    )
    session.add(run)
    session.flush()
    record = registry.add_candidate(
        session,
        "arm",
        offsets=np.zeros(6),
        covariance=None,
        observability=None,
        verdict=None,
        residuals=None,
        run_id=run.id,
        software_version="zerocal test",
        who="solver",
        clock=Ticks(),
    )
    session.commit()
    assert record.run == run.id and record.std is None
    assert registry.versions(session, "arm")[1].run == run.id
