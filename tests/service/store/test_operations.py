"""Checks and calibrations of stored robots on the emulated cell, through the real store.

Every test runs on a SQLite file and on the real PostgreSQL server. At the end
of each, every version a calibration stored is solved again from its stored
contacts and must give the same offsets to 1e-12 rad (the reproducibility
promise). Faults are injected into the emulated arm only through
``Operations(arm_hook=...)``: a plate that is not there cannot be produced on
demand otherwise.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import event, func, select
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from calibration.identify.kinematic import solve_model
from calibration.io.export import calibrated_urdf
from service.commands.robot import robot_add, robot_knock
from service.commands.robot_versions import robot_activate, robot_export, robot_rollback
from service.drivers.connect import load_stored_setup
from service.drivers.emulated import arm_state
from service.runs.context import Store, open_store
from service.runs.journal import Request, stored_samples
from service.runs.operations import Operations
from service.runs.provenance import resolve_version
from service.store import registry
from service.store.models import (
    Contact,
    ContactRole,
    OffsetVersion,
    Requester,
    Run,
    VersionState,
)
from sim.faults import PlateMissingFault
from tests.support.cells import EXAMPLE, EXAMPLES, HORIZONTAL_AXIAL

T0 = datetime(2026, 12, 15, 8, 0, tzinfo=UTC)
OPERATOR = Request(Requester.OPERATOR, "ana", "test calibration")
SMALL = "[calibration]\ncontacts = 24\n"  # a quicker calibration, still well identified
TABLE_AND_WALL = (
    HORIZONTAL_AXIAL
    + """[[planes]]
name = "wall"
point = [0.0, 0.55, 0.25]
normal = [0.0, -1.0, 1.0]
size = [0.25, 0.25]
"""
)


@dataclass
class Clock:
    """The wall clock of a test: moves only when told."""

    now: datetime = T0

    def __call__(self) -> datetime:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += timedelta(seconds=seconds)


@pytest.fixture
def clock() -> Clock:
    return Clock()


def _opened(url: str, clock: Clock) -> Iterator[Store]:
    with open_store(url, environ={}, config={}, clock=clock) as opened:
        yield opened
        _assert_versions_reproduce(opened.engine)


@pytest.fixture
def store(database_url: str, clock: Clock) -> Iterator[Store]:
    """The store on both backends: for what the backend could change (runs, versions, locks)."""
    yield from _opened(database_url, clock)


@pytest.fixture
def sqlite_store(tmp_path: Path, clock: Clock) -> Iterator[Store]:
    """The store on SQLite only: for the gates, whose decisions no backend changes."""
    yield from _opened(f"sqlite:///{tmp_path / 'gates.db'}", clock)


def _assert_versions_reproduce(engine: Engine) -> None:
    """Every stored candidate re-solved from its stored contacts gives its offsets (1e-12)."""
    with Session(engine) as session:
        for robot in registry.robots(session):
            setup = load_stored_setup(registry.robot_row(session, robot.name))
            for version in registry.versions(session, robot.name):
                if version.run is None:
                    continue
                again = resolve_version(session, setup, version)
                assert np.max(np.abs(again.offsets - version.offsets)) <= 1e-12, version.version


def _add(
    store: Store, tmp_path: Path, name: str = "arm", *, setup: Path = EXAMPLE, config: str = SMALL
) -> None:
    path = tmp_path / f"{name}.toml"
    path.write_text(config, encoding="utf-8")
    robot_add(store, name, setup=setup, driver="sim", who="ana", config_path=path)


def _versions(store: Store, name: str = "arm") -> list:
    with store.sessions() as session:
        return registry.versions(session, name)


def test_a_calibration_from_good_contacts_is_activated_and_a_check_sees_the_calibrated_arm(
    store: Store, tmp_path: Path, clock: Clock
):
    _add(store, tmp_path)
    before = store.operations.run_check("arm", request=OPERATOR)
    outcome = store.operations.run_calibration("arm", request=OPERATOR)
    assert outcome.activated and outcome.state.value == "succeeded"
    assert [g.passed for g in outcome.gates.gates] == [True] * 4
    assert outcome.candidate.version == 1 and outcome.candidate.state == VersionState.ACTIVE
    assert outcome.held_out == len([k for k in range(outcome.contacts) if k % 5 == 4])
    with store.sessions() as session:
        truth = arm_state(session, registry.robot_row(session, "arm"), clock=clock).true_offsets
    # Within 5 std of the truth on every joint (the emulated arm holds its offsets).
    assert np.all(np.abs(outcome.result.offsets - truth) < 5 * outcome.result.std)
    after = store.operations.run_check("arm", request=OPERATOR)
    assert before.rms_m > 2e-4  # a few mrad off: tenths of a mm
    assert after.rms_m < 3e-5 and after.version == 1  # the same arm, now calibrated
    versions = _versions(store)
    assert [v.version for v in versions] == [0, 1]  # a check never writes a version
    with store.sessions() as session:
        roles = session.execute(
            select(Contact.role, func.count())
            .where(Contact.run_id == after.run)
            .group_by(Contact.role)
        ).all()
    assert roles == [("check", len(after.residuals_m))]


ON_ROBOTS = re.compile(r"\b(FROM|JOIN) robots\b")


@pytest.mark.parametrize("kind", ["check", "calibration"])
def test_a_run_looks_its_robot_up_by_name_once_and_the_monitor_locks_it_by_id(
    store: Store, tmp_path: Path, kind: str
):
    """The robot resolved at the run's start is handed down: the registry and the monitor reuse it.

    Every statement the run sends to the real database is seen: a lookup by
    name is a statement on ``robots`` that compares ``robots.name``. On
    PostgreSQL the monitor's update still locks the robot's row, by its id.
    """
    _add(store, tmp_path)
    sent: list[str] = []

    def seen(_connection, _cursor, statement: str, *_rest) -> None:
        sent.append(statement)

    event.listen(store.engine, "before_cursor_execute", seen)
    try:
        if kind == "check":
            outcome = store.operations.run_check("arm", request=OPERATOR)
        else:
            outcome = store.operations.run_calibration("arm", request=OPERATOR)
    finally:
        event.remove(store.engine, "before_cursor_execute", seen)
    assert outcome.accuracy is not None  # every step ran, the monitor's update too
    on_robots = [s for s in sent if ON_ROBOTS.search(s)]
    by_name = [s for s in on_robots if "robots.name =" in s]
    assert len(by_name) == 1, by_name
    locked = [s for s in on_robots if "FOR UPDATE" in s]
    if store.engine.dialect.name == "postgresql":
        assert len(locked) == 1 and "robots.id =" in locked[0], locked
    else:
        assert locked == []  # SQLite's transactions are serial already (BEGIN IMMEDIATE)


def test_an_arm_with_wrong_links_gets_a_larger_model_that_its_checks_then_use(
    sqlite_store: Store, tmp_path: Path
):
    """The realistic cell (links off by 0.1-0.2 mm): the offsets alone cannot fit its contacts.

    The calibration chooses a larger level by held-out contacts, stores the
    whole model, and a check measures with it: within the noise of the
    contacts, where the offsets-only model leaves tenths of a millimetre.
    """
    realistic = EXAMPLES / "cell_realistic.toml"
    _add(sqlite_store, tmp_path, setup=realistic, config="[calibration]\ncontacts = 40\n")
    outcome = sqlite_store.operations.run_calibration("arm", request=OPERATOR)
    assert outcome.result.model is not None and outcome.result.model.level != "offsets"
    assert outcome.activated, outcome.gates.summary()
    stored = outcome.candidate.model
    assert stored.level == outcome.result.model.level
    np.testing.assert_array_equal(stored.frame_errors, outcome.result.model.frame_errors)
    after = sqlite_store.operations.run_check("arm", request=OPERATOR)
    assert after.version == outcome.candidate.version
    assert after.rms_m < 3e-5, after.residuals_m  # measured with the whole model
    offsets_only = solve_model(
        _setup(sqlite_store), _fit(sqlite_store, outcome.run), model="offsets"
    )
    assert offsets_only.residual_rms_m > 1e-4  # what the offsets alone would have left


def test_the_next_calibration_is_weighed_with_the_noise_the_robot_has_shown(
    sqlite_store: Store, tmp_path: Path
):
    """Learned from its accepted residuals: the active version's residual scale and solve noise."""
    # Settings that claim a little less contact noise than the service's emulated cell shows:
    # the first calibration is accepted (within the chi-square bound) with a
    # residual scale above 1, which the next calibration's noise model takes.
    config = "[calibration]\ncontacts = 40\n[noise]\np_std_m = 2.5e-6\nq_std_rad = 7.5e-6\n"
    _add(sqlite_store, tmp_path, config=config)
    first = sqlite_store.operations.run_calibration("arm", request=OPERATOR)
    assert first.activated, first.gates.summary()
    scale = first.candidate.residuals["sigma_scale"]
    assert scale > 1.0  # the residuals say the settings claimed too little
    second = sqlite_store.operations.run_calibration("arm", request=OPERATOR)
    with sqlite_store.sessions() as session:
        used = [session.get_one(Run, run).solve_config["noise"] for run in (first.run, second.run)]
    assert used[0] == {"q_std_rad": 7.5e-6, "p_std_m": 2.5e-6}
    assert used[1]["p_std_m"] == pytest.approx(2.5e-6 * scale)
    assert used[1]["q_std_rad"] == pytest.approx(7.5e-6 * scale)


def _setup(store: Store):
    with store.sessions() as session:
        return load_stored_setup(registry.robot_row(session, "arm"))


def _fit(store: Store, run_id: int):
    setup = _setup(store)
    with store.sessions() as session:
        fit, _ = stored_samples(session, run_id, [p.name for p in setup.plates], [ContactRole.FIT])
    return fit


def test_the_check_poses_are_chosen_once_and_reused(sqlite_store: Store, tmp_path: Path):
    _add(sqlite_store, tmp_path)
    first = sqlite_store.operations.run_check("arm", 4, request=OPERATOR)
    second = sqlite_store.operations.run_check("arm", 4, request=OPERATOR)
    with sqlite_store.sessions() as session:
        poses = registry.robot_row(session, "arm").check_poses
        runs = session.scalars(select(Run).order_by(Run.id)).all()
    assert poses is not None and len(poses["plate"]) == 4
    assert [r.kind for r in runs] == ["check", "check"] and len(second.residuals_m) == 4
    # The same poses, different noise: the two checks agree within a few noise levels.
    assert abs(first.rms_m - second.rms_m) < 0.1 * first.rms_m


def test_a_candidate_whose_verdict_is_not_ok_is_rejected_and_says_why(
    sqlite_store: Store, tmp_path: Path
):
    # The robot's noise model claims 1e-8: the contacts' real noise fails the chi-square.
    config = SMALL + "[noise]\nq_std_rad = 1e-8\np_std_m = 1e-8\n"
    _add(sqlite_store, tmp_path, config=config)
    outcome = sqlite_store.operations.run_calibration("arm", request=OPERATOR)
    assert outcome.gates.outcome == "reject" and outcome.gates.deciding.name == "verdict"
    assert outcome.state.value == "rejected" and "verdict" in outcome.reason
    assert outcome.candidate.state == VersionState.REJECTED
    with sqlite_store.sessions() as session:
        assert registry.active_version(session, "arm").version == 0


def test_a_candidate_that_misses_identifiable_offsets_is_rejected(
    sqlite_store: Store, tmp_path: Path, clock
):
    # A table and a sloped wall, an axial probe: the design expects q1..q5 (q6
    # turns the probe about its own axis). With the wall gone (fault injection:
    # a plate that is not there), the table's contacts cannot tell q1.
    setup = tmp_path / "table_and_wall.toml"
    setup.write_text(TABLE_AND_WALL, encoding="utf-8")
    _add(sqlite_store, tmp_path, setup=setup, config="[calibration]\ncontacts = 60\n")
    ops = Operations(
        sqlite_store.engine,
        clock=clock,
        arm_hook=lambda arm: arm.inject(PlateMissingFault(plate=1)),
    )
    outcome = ops.run_calibration("arm", request=OPERATOR)
    assert outcome.gates.outcome == "reject"
    identified = outcome.gates.gates[2]
    assert identified.name == "identified" and not identified.passed
    assert not outcome.result.identifiable[0] and "q1" in identified.reason
    assert outcome.candidate.state == VersionState.REJECTED


def test_a_candidate_no_better_than_the_active_version_is_rejected(
    sqlite_store: Store, tmp_path: Path
):
    _add(sqlite_store, tmp_path)
    assert sqlite_store.operations.run_calibration("arm", request=OPERATOR).activated
    again = sqlite_store.operations.run_calibration("arm", request=OPERATOR)  # nothing drifted
    assert again.gates.outcome == "reject" and again.gates.deciding.name == "held_out"
    assert "nothing to gain" in again.gates.deciding.reason
    with sqlite_store.sessions() as session:
        assert registry.active_version(session, "arm").version == 1


def test_a_knock_is_parked_for_an_operator_who_can_activate_it(sqlite_store: Store, tmp_path: Path):
    _add(sqlite_store, tmp_path)
    robot_knock(sqlite_store, "arm", np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.05]))
    outcome = sqlite_store.operations.run_calibration("arm", request=OPERATOR)
    assert outcome.gates.outcome == "park" and outcome.gates.deciding.name == "jump"
    assert "q6" in outcome.gates.deciding.reason
    assert outcome.candidate.state == VersionState.PARKED
    with sqlite_store.sessions() as session:
        assert registry.active_version(session, "arm").version == 0
    record = robot_activate(
        sqlite_store, "arm", 1, reason="arm inspected: tool remounted", who="ana"
    )
    assert record.active and record.state == VersionState.ACTIVE
    with sqlite_store.sessions() as session:
        events = registry.events(session, "arm")
    assert [(e.version, e.kind.value) for e in events][-2:] == [(1, "park"), (1, "activate")]
    assert events[-1].who == "ana" and events[-1].reason == "arm inspected: tool remounted"


def test_rollback_after_two_calibrations_makes_the_first_active(store: Store, tmp_path: Path):
    _add(store, tmp_path)
    first = store.operations.run_calibration("arm", request=OPERATOR)
    robot_knock(store, "arm", np.array([0.0, 0.004, 0.0, 0.0, 0.0, 0.0]))  # worth a calibration
    second = store.operations.run_calibration("arm", request=OPERATOR)
    assert first.activated and second.activated
    back = robot_rollback(store, "arm", reason="second calibration suspected", who="ana")
    assert back.version == 1 and back.active
    with store.sessions() as session:
        events = [(e.version, e.kind.value) for e in registry.events(session, "arm")]
        setup = load_stored_setup(registry.robot_row(session, "arm"))
    assert events[-4:] == [(1, "activate"), (2, "create"), (2, "activate"), (1, "rollback")]
    urdf = tmp_path / "arm.urdf"
    exported = robot_export(store, "arm", urdf=urdf)
    assert exported.version.version == 1
    assert urdf.read_text(encoding="utf-8") == calibrated_urdf(setup.robot, first.candidate.offsets)


def test_a_later_command_sees_the_drift_that_happened_since(
    sqlite_store: Store, tmp_path: Path, clock
):
    drifting = tmp_path / "drifting.toml"
    drifting.write_text(
        EXAMPLE.read_text(encoding="utf-8")
        + "\n[sim.drift]\nthermal_plateau = [0.0, 0.002, -0.002, 0.0, 0.0, 0.0]\n"
        "thermal_time_constant = 3600.0\n",
        encoding="utf-8",
    )
    _add(sqlite_store, tmp_path, setup=drifting)
    assert sqlite_store.operations.run_calibration("arm", request=OPERATOR).activated
    fresh = sqlite_store.operations.run_check("arm", request=OPERATOR)
    clock.advance(6 * 3600)  # six hours idle: the arm has warmed to its plateau
    later = sqlite_store.operations.run_check("arm", request=OPERATOR)
    with sqlite_store.sessions() as session:
        state = arm_state(session, registry.robot_row(session, "arm"), clock=clock)
    assert state.emulated_time_s > 6 * 3600
    assert later.rms_m > 3 * fresh.rms_m  # the drift shows in the check


def test_no_version_without_a_run_and_no_run_without_its_end(sqlite_store: Store, tmp_path: Path):
    _add(sqlite_store, tmp_path)
    sqlite_store.operations.run_calibration("arm", request=OPERATOR)
    with sqlite_store.sessions() as session:
        runs = session.scalars(select(Run)).all()
        versions = session.scalars(select(OffsetVersion)).all()
    assert all(r.state in ("succeeded", "rejected") and r.ended_at is not None for r in runs)
    assert {v.run_id for v in versions} == {None, runs[0].id}
