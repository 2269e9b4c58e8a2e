"""The cell controller's events and observations reach the drift monitor, whole or not at all.

On both backends, a sim robot of the example cell. A collision widens the
estimate, raises a knock alert and requests a calibration (a second one
reuses the waiting request); a protective stop requests a check; an observed
TCP error far over the prediction is a knock. Bad reports write nothing.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import func, select, text
from sqlalchemy.exc import IntegrityError

from calibration.errors import InputError
from service.commands.robot import robot_add
from service.runs.context import open_store
from service.runs.controller_inputs import report_event, report_observation
from service.runs.monitor import Monitor
from service.store import schedule
from service.store.models import AccuracyEstimate, ControllerEvent, Run
from tests.support.cells import EXAMPLE
from tests.support.clocks import FrozenClock

T0 = datetime(2026, 12, 19, 6, 0, tzinfo=UTC)


@pytest.fixture
def cell(database_url: str):
    clock = FrozenClock(T0)
    with open_store(database_url, environ={}, config={}, clock=clock) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        yield store, Monitor(store.sessions), clock


def _count(store, model) -> int:
    with store.sessions() as session:
        return int(session.scalar(select(func.count()).select_from(model)) or 0)


def test_a_collision_widens_the_estimate_and_requests_one_calibration(cell):
    store, monitor, clock = cell
    clock.now = T0 + timedelta(minutes=1)
    stop = report_event(store, monitor, "cell1", "protective_stop", at=None, who="plc-1")
    assert stop.request == "check" and stop.request_run_id is not None
    before = stop.estimate.tcp_error_std_m
    clock.now = T0 + timedelta(minutes=2)
    hit = report_event(store, monitor, "cell1", "collision", at=clock.now, who="plc-1")
    assert hit.request == "calibration" and hit.request_run_id != stop.request_run_id
    assert hit.estimate.tcp_error_std_m > 2 * before  # widened by the knock's std
    again = report_event(store, monitor, "cell1", "collision", at=None, who="plc-2")
    assert again.request_run_id == hit.request_run_id  # the waiting calibration covers it
    with store.sessions() as session:
        runs = session.scalars(select(Run).order_by(Run.id)).all()
        assert [(r.kind, r.state, r.requested_by, r.requester) for r in runs] == [
            ("check", "planned", "api", "plc-1"),
            ("calibration", "planned", "api", "plc-1"),
        ]
        knocks = [a for a in schedule.alerts(session, "cell1") if a.kind == "knock"]
        assert len(knocks) == 2 and "collision reported by plc-1" in knocks[0].reason
        events = session.scalars(select(ControllerEvent).order_by(ControllerEvent.id)).all()
        assert [(e.kind, e.reported_by, e.request_run_id) for e in events] == [
            ("protective_stop", "plc-1", stop.request_run_id),
            ("collision", "plc-1", hit.request_run_id),
            ("collision", "plc-2", hit.request_run_id),
        ]
    assert _count(store, AccuracyEstimate) == 3


def test_an_observation_far_over_the_prediction_is_a_knock(cell):
    store, monitor, clock = cell
    calm = report_observation(
        store, monitor, "cell1", error_m=0.0, std_m=2e-4, at=None, who="vision"
    )
    assert calm.request is None and not calm.estimate.update.knock_suspected
    clock.now = T0 + timedelta(minutes=5)
    far = report_observation(
        store, monitor, "cell1", error_m=0.02, std_m=2e-4, at=None, who="vision"
    )
    assert far.estimate.update.knock_suspected and far.request == "calibration"
    with store.sessions() as session:
        detail = session.scalars(select(ControllerEvent.detail).order_by(ControllerEvent.id)).all()
    assert detail[1]["error_m"] == 0.02 and detail[1]["knock_suspected"] is True
    assert detail[1]["nis"] > detail[1]["limit"]


@pytest.mark.parametrize(
    ("report", "words"),
    [
        (dict(kind="crash"), "unknown event 'crash'; expected one of"),
        (dict(kind="collision", at=datetime(2026, 12, 19, 6, 0)), "needs its zone"),
        (dict(kind="collision", at=T0 + timedelta(hours=1)), "is in the future"),
        (dict(error_m=1e-3, std_m=0.0), "std_m: must be > 0"),
        (dict(error_m=-1e-3, std_m=1e-4), "error_m: expected a length in metres"),
        (dict(error_m=float("nan"), std_m=1e-4), "error_m: expected a length"),
        (dict(error_m=5.0, std_m=1e-4), r"error_m: expected a length in metres in \[0, 1.0\]"),
    ],
)
def test_a_bad_report_is_refused_and_writes_nothing(cell, report, words):
    store, monitor, _ = cell
    with pytest.raises(InputError, match=words):
        if "kind" in report:
            report_event(store, monitor, "cell1", who="plc", **{"at": None, **report})
        else:
            report_observation(store, monitor, "cell1", at=None, who="plc", **report)
    assert (_count(store, ControllerEvent), _count(store, AccuracyEstimate)) == (0, 0)
    assert _count(store, Run) == 0


def test_the_events_are_append_only(cell):
    store, monitor, _ = cell
    report_event(store, monitor, "cell1", "power_cycle", at=None, who="plc")
    for statement in (
        "UPDATE controller_events SET kind = 'collision'",
        "DELETE FROM controller_events",
    ):
        with store.sessions() as session, pytest.raises(IntegrityError, match="append-only"):
            session.execute(text(statement))
            session.commit()
