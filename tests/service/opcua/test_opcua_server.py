"""The OPC UA server end to end: a real asyncua client on loopback, a real store, the daemon.

One server per backend (SQLite file, PostgreSQL) for the module; each test
has robots of its own. What the server shows is compared with the status
read model at the same (frozen) instant; writes are checked in the store.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from dataclasses import replace
from datetime import timedelta
from pathlib import Path

import pytest
from asyncua import Client, ua
from sqlalchemy import select

from service.commands.robot import robot_add
from service.commands.schedule import robot_plan
from service.daemon.loop import Daemon
from service.opcua.events import DueWatch
from service.opcua.model import ITEM_STATES, VARIABLES, Machinery, machinery_of
from service.runs.controller_inputs import report_event
from service.runs.status import RobotActivity, RobotStatus, robot_status
from service.scheduling.plan import Window
from service.store import registry, schedule
from service.store.models import ControllerEvent, Run
from service.store.schedule import AlertRecord, BookingRecord
from service.store.tokens import audit
from tests.service.opcua.conftest import T0, Cell, call, robot_node, run, serving
from tests.support.cells import EXAMPLE

ROBOTS = (
    "values",
    "fresh",
    "forced",
    "refused",
    "badinput",
    "reported",
    "planned",
    "unplanned",
    "knocked",
)
WOKEN: list[str] = []  # one entry a write that woke the (stand-in) daemon: on_write's calls


@pytest.fixture(scope="module")
def cell(module_database_url: str) -> Iterator[Cell]:
    with serving(module_database_url, on_write=lambda: WOKEN.append("write")) as served:
        for name in ROBOTS:
            robot_add(served.store, name, setup=EXAMPLE, driver="sim", who="test")
        # An estimate for "values" (a power cycle widens the filter from its prior).
        report_event(served.store, served.monitor, "values", "power_cycle", at=None, who="test")
        served.thread.refresh()  # every robot seen once before the tests act
        yield served


def _runs(cell: Cell, robot: str) -> list[Run]:
    with cell.store.sessions() as session:
        robot_id = registry.robot_row(session, robot).id
        return list(session.scalars(select(Run).where(Run.robot_id == robot_id)))


def _bad(result: ua.CallMethodResult) -> tuple[str, list[str]]:
    """Return the result's status name and its diagnostic messages."""
    messages = [d.AdditionalInfo for d in result.InputArgumentDiagnosticInfos or [] if d]
    return ua.StatusCode(result.StatusCode.value).name, messages


def test_each_robot_is_an_object_under_machines_shaped_after_machinery(cell):
    async def browse(client: Client) -> dict[str, object]:
        idx, node = await robot_node(client, "fresh")
        machines = await client.nodes.objects.get_child(f"{idx}:Machines")
        names = {(await c.read_browse_name()).Name for c in await machines.get_children()}
        children = {(await c.read_browse_name()).Name for c in await node.get_children()}
        type_name = await client.get_node(await node.read_type_definition()).read_browse_name()
        blocks = f"{idx}:MachineryBuildingBlocks"
        shown = {}
        for machine in ("MachineryItemState", "MachineryOperationMode"):
            current = await node.get_child([blocks, f"{idx}:{machine}", "0:CurrentState"])
            state = client.get_node(await (await current.get_child("0:Id")).read_value())
            shown[machine] = (
                (await current.read_value()).Text,
                await (await current.get_child("0:Number")).read_value(),
                (await state.read_browse_name()).Name,
                await (await state.get_child("0:StateNumber")).read_value(),
            )
        uri = await node.get_child([f"{idx}:Identification", f"{idx}:ProductInstanceUri"])
        return {
            "robots": names,
            "children": children,
            "type": type_name.Name,
            "shown": shown,
            "uri": await uri.read_value(),
        }

    async def main() -> dict[str, object]:
        async with cell.client("rita") as client:
            return await browse(client)

    seen = run(main())
    assert set(ROBOTS) <= seen["robots"]
    assert seen["type"] == "ZerocalRobotType"
    expected = {n for n, *_ in VARIABLES} | {
        "ForceCalibration",
        "ReportEvent",
        "Identification",
        "MachineryBuildingBlocks",
        "MotionDevices",
    }
    assert seen["children"] == expected
    # The state names and numbers of OPC 40001-1; CurrentState's Id names the state's node.
    assert seen["shown"] == {
        "MachineryItemState": ("NotExecuting", 2, "NotExecuting", 2),
        "MachineryOperationMode": ("None", 0, "None", 0),
    }
    assert ITEM_STATES["NotExecuting"] == 2
    assert seen["uri"] == "urn:zerocal:robot:fresh"


def test_the_variables_are_the_status_read_model_at_the_same_instant(cell):
    async def read(robot: str) -> dict[str, ua.DataValue]:
        async with cell.client() as client:  # anonymous: reading is allowed ("read")
            idx, node = await robot_node(client, robot)
            return {
                name: await (await node.get_child(f"{idx}:{name}")).read_data_value(
                    raise_on_bad_status=False
                )
                for name, *_ in VARIABLES
            }

    shown = {k: v.Value.Value for k, v in run(read("values")).items()}
    with cell.store.sessions() as session:
        status = robot_status(
            session, cell.monitor, "values", cell.config.policy("values"), cell.clock()
        )
    acc = status.accuracy
    assert acc is not None
    crossing = acc.seconds_to_crossing
    assert shown == {
        "CalibrationState": status.state.value,
        "EstimatedErrorMm": acc.tcp_error_m * 1e3,
        "ErrorStdMm": acc.tcp_error_std_m * 1e3,
        "ErrorUpperBoundMm": acc.upper_bound_m * 1e3,
        "ThresholdMm": acc.threshold_m * 1e3,
        "ProbabilityOverThreshold": acc.probability_over_threshold,
        "SecondsToPredictedCrossing": -1.0 if crossing is None else crossing,
        "ActiveVersion": status.active.version,
        "ActiveVersionHash": status.active.hash,
        "ActiveOffsetsRad": [float(v) for v in status.active.offsets],
        "Alerts": [f"{a.kind}: {a.reason}" for a in status.alerts],
    }
    # Before its first estimate a robot's accuracy is "waiting for initial data".
    fresh = run(read("fresh"))
    waiting = {k for k, v in fresh.items() if v.StatusCode.name == "BadWaitingForInitialData"}
    assert waiting == {
        "EstimatedErrorMm",
        "ErrorStdMm",
        "ErrorUpperBoundMm",
        "ProbabilityOverThreshold",
        "SecondsToPredictedCrossing",
    }
    assert fresh["ThresholdMm"].Value.Value == 0.5  # the policy's, known before any estimate
    assert fresh["CalibrationState"].Value.Value == "idle"


def test_a_robot_added_to_the_store_appears_at_the_next_refresh(cell):
    robot_add(cell.store, "late", setup=EXAMPLE, driver="sim", who="test")

    async def main() -> str:
        async with cell.client("rita") as client:
            idx = await client.get_namespace_index("urn:zerocal")
            deadline = time.monotonic() + 30  # the refresh runs every 0.2 s
            while True:
                try:
                    node = await client.nodes.objects.get_child([f"{idx}:Machines", f"{idx}:late"])
                    return await (await node.get_child(f"{idx}:CalibrationState")).read_value()
                except ua.uaerrors.BadNoMatch:
                    if time.monotonic() > deadline:
                        raise
                    await asyncio.sleep(0.1)

    assert run(main()) == "idle"


def test_an_operator_forces_a_calibration_in_her_name_once(cell):
    async def main() -> tuple[ua.CallMethodResult, ua.CallMethodResult]:
        async with cell.client("ana") as client:
            first = await call(client, "forced", "ForceCalibration", "plate re-fixed")
            second = await call(client, "forced", "ForceCalibration", "again")
            return first, second

    woken = len(WOKEN)
    first, second = run(main())
    assert first.StatusCode.is_good()
    assert len(WOKEN) == woken + 1  # the daemon is woken by the write, not by the refusal
    (run_id,) = [v.Value for v in first.OutputArguments]
    (planned,) = _runs(cell, "forced")
    assert (planned.id, planned.kind, planned.state) == (run_id, "calibration", "planned")
    assert (planned.requester, planned.reason) == ("ana", "plate re-fixed")
    status, messages = _bad(second)
    assert status == "BadInvalidArgument"
    assert f"a forced calibration is already planned: run {run_id}" in messages[0]
    with cell.store.sessions() as session:
        (entry,) = audit(session, robot="forced")
    assert (entry.who, entry.role, entry.action) == ("ana", "operator", "force_calibration")
    assert entry.detail == {"interface": "opcua", "run": run_id, "reason": "plate re-fixed"}


def test_read_controller_and_anonymous_users_may_not_force_a_calibration(cell):
    async def attempt(user: str | None) -> ua.CallMethodResult:
        async with cell.client(user) as client:
            return await call(client, "refused", "ForceCalibration", "let me")

    woken = len(WOKEN)
    for user in ("rita", "carl", None):
        status, messages = _bad(run(attempt(user)))
        assert status == "BadUserAccessDenied", user
        assert "needs role operator" in messages[0] or "anonymous may not" in messages[0]

    async def high_level() -> None:  # what a plain client sees: the Bad status raised
        async with cell.client("rita") as client:
            idx, node = await robot_node(client, "refused")
            await node.call_method(f"{idx}:ForceCalibration", "let me")

    with pytest.raises(ua.uaerrors.BadUserAccessDenied):
        run(high_level())
    assert _runs(cell, "refused") == []
    assert len(WOKEN) == woken  # nothing written: no one woken
    with cell.store.sessions() as session:
        assert audit(session, robot="refused") == []


def test_bad_input_is_refused_naming_what_was_wrong_and_writes_nothing(cell):
    async def main() -> list[ua.CallMethodResult]:
        async with cell.client("ana") as ana, cell.client("carl") as carl:
            return [
                await call(ana, "badinput", "ForceCalibration", "   "),
                await call(ana, "badinput", "ForceCalibration", "x" * 1001),
                await call(ana, "badinput", "ForceCalibration"),
                await call(ana, "badinput", "ForceCalibration", "a", "b"),
                await call(carl, "badinput", "ReportEvent", "meteor"),
                await call(carl, "badinput", "ReportEvent", "observation"),
            ]

    blank, long, missing, extra, meteor, observation = (_bad(r) for r in run(main()))
    assert blank == ("BadInvalidArgument", ["Reason: say why the calibration is forced"])
    assert long == ("BadInvalidArgument", ["Reason: at most 1000 characters, got 1001"])
    assert missing == ("BadArgumentsMissing", [])
    assert extra[0] == "BadTooManyArguments"
    kinds = "['collision', 'joint_replaced', 'power_cycle', 'protective_stop']"
    assert meteor == (
        "BadInvalidArgument",
        [f"kind: unknown event 'meteor'; expected one of {kinds}"],
    )
    assert observation[0] == "BadInvalidArgument"
    assert _runs(cell, "badinput") == []
    with cell.store.sessions() as session:
        robot_id = registry.robot_row(session, "badinput").id
        assert (
            session.scalars(
                select(ControllerEvent).where(ControllerEvent.robot_id == robot_id)
            ).all()
            == []
        )
        assert audit(session, robot="badinput") == []


def test_a_controller_reports_an_event_and_an_operator_may_not(cell):
    async def main() -> tuple[ua.CallMethodResult, ua.CallMethodResult]:
        async with cell.client("carl") as carl, cell.client("ana") as ana:
            reported = await call(carl, "reported", "ReportEvent", "protective_stop")
            refused = await call(ana, "reported", "ReportEvent", "collision")
            return reported, refused

    reported, refused = run(main())
    assert reported.StatusCode.is_good()
    event_id, request, request_run = [v.Value for v in reported.OutputArguments]
    with cell.store.sessions() as session:
        (event,) = session.scalars(
            select(ControllerEvent).where(
                ControllerEvent.robot_id == registry.robot_row(session, "reported").id
            )
        ).all()
        (entry,) = audit(session, robot="reported")
    assert (event.id, event.kind, event.reported_by) == (event_id, "protective_stop", "carl")
    (check,) = _runs(cell, "reported")  # a protective stop requests a check
    assert (request, request_run, check.kind, check.requester) == (
        "check",
        check.id,
        "check",
        "carl",
    )
    assert (entry.who, entry.action) == ("carl", "report_event")
    assert _bad(refused)[0] == "BadUserAccessDenied"


def _plan(tmp_path: Path, robot: str) -> Path:
    """Write a plan: a job now (until T0 + 50 min), the next at T0 + 4 h."""

    def iso(minutes: int) -> str:
        return (T0 + timedelta(minutes=minutes)).isoformat().replace("+00:00", "Z")

    doc = {
        "robot": robot,
        "horizon": {"start": iso(-10), "end": iso(8 * 60)},
        "jobs": [
            {"id": "J1", "start": iso(-10), "end": iso(50)},
            {"id": "J2", "start": iso(240), "end": iso(300)},
        ],
    }
    path = tmp_path / f"{robot}.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


class _Events:
    """A subscription handler that queues the events it receives."""

    def __init__(self) -> None:
        self.queue: asyncio.Queue[object] = asyncio.Queue()

    def event_notification(self, event: object) -> None:
        self.queue.put_nowait(event)

    async def next_of(self, robot: str) -> object:
        """Return the next event of ``robot`` (others skipped); fail after 30 s."""
        while True:
            event = await asyncio.wait_for(self.queue.get(), timeout=30)
            if event.Robot == robot:  # type: ignore[attr-defined]
                return event


async def _subscribe(client: Client, source: str | None) -> _Events:
    """Subscribe to CalibrationDue events of the Server object, or of robot ``source``."""
    idx = await client.get_namespace_index("urn:zerocal")
    event_type = await client.nodes.base_event_type.get_child(f"{idx}:CalibrationDueEventType")
    node = client.nodes.server if source is None else (await robot_node(client, source))[1]
    handler = _Events()
    subscription = await client.create_subscription(50, handler)
    await subscription.subscribe_events(node, event_type)
    return handler


def test_calibration_due_is_sent_when_the_scheduler_books_or_cannot_book_a_calibration(
    cell, tmp_path
):
    robot_plan(cell.store, "planned", _plan(tmp_path, "planned"))
    cell.thread.refresh()

    async def main() -> tuple[object, object, tuple[str, str]]:
        async with cell.client("ana") as client:
            idx, node = await robot_node(client, "planned")
            blocks = [f"{idx}:MachineryBuildingBlocks"]
            states = []
            for machine in ("MachineryItemState", "MachineryOperationMode"):
                current = await node.get_child([*blocks, f"{idx}:{machine}", "0:CurrentState"])
                states.append((await current.read_value()).Text)
            events = await _subscribe(client, None)
            for robot in ("planned", "unplanned"):  # "unplanned" has no plan: no window
                forced = await call(client, robot, "ForceCalibration", "new gripper")
                assert forced.StatusCode.is_good()
            daemon = Daemon(cell.store, cell.config, clock=cell.clock)
            await asyncio.to_thread(daemon.tick)  # books "planned" in the window after J1
            await asyncio.to_thread(cell.thread.refresh)
            booked = await events.next_of("planned")
            return booked, await events.next_of("unplanned"), (states[0], states[1])

    booked, alert, machinery = run(main())
    assert machinery == ("Executing", "Processing")  # in job J1
    with cell.store.sessions() as session:
        booking = schedule.live_booking(session, "planned")
        (standing,) = schedule.alerts(session, "unplanned")
    assert booking is not None and booking.kind == "calibration"
    assert booking.window.start == T0 + timedelta(minutes=50)
    assert (booked.Reason, booked.WindowStart) == (booking.reason, booking.window.start)
    assert "booked in the window starting" in booked.Message.Text
    assert booked.Severity == 300
    assert standing.kind == "no_window"
    assert (alert.Reason, alert.WindowStart, alert.Severity) == (standing.reason, None, 700)
    assert alert.Message.Text == "unplanned needs a calibration (no_window alert)"


def test_calibration_due_is_sent_from_the_robot_when_a_collision_is_reported(cell):
    async def main() -> object:
        async with cell.client("carl") as client:
            events = await _subscribe(client, "knocked")
            result = await call(client, "knocked", "ReportEvent", "collision")
            assert result.StatusCode.is_good()
            return await events.next_of("knocked")  # the write's own refresh sends it

    event = run(main())
    assert event.Reason.startswith("collision reported by carl at ")
    assert event.WindowStart is None  # requested, not booked yet
    assert event.Message.Text == "knocked needs a calibration (knock alert)"
    with cell.store.sessions() as session:
        (alert,) = schedule.alerts(session, "knocked")
    assert (alert.kind, alert.reason) == ("knock", event.Reason)


def _status_of(cell: Cell, robot: str) -> RobotStatus:
    with cell.store.sessions() as session:
        return robot_status(session, cell.monitor, robot, cell.config.policy(robot), cell.clock())


def test_the_machinery_state_and_mode_follow_the_robot_state(cell):
    fresh = _status_of(cell, "fresh")
    assert machinery_of(None) == Machinery("NotAvailable", "None")
    assert machinery_of(fresh) == Machinery("NotExecuting", "None")
    for state in (RobotActivity.CHECKING, RobotActivity.CALIBRATING):
        assert machinery_of(replace(fresh, state=state)) == Machinery("Executing", "Maintenance")
    in_job = replace(fresh, state=RobotActivity.IN_PRODUCTION, job="J1")
    assert machinery_of(in_job) == Machinery("Executing", "Processing")
    # An alert does not stop production: the job decides.
    assert machinery_of(replace(in_job, state=RobotActivity.ALERT)).item_state == "Executing"
    assert machinery_of(replace(fresh, state=RobotActivity.ALERT)).item_state == "NotExecuting"


def test_a_booking_moved_at_each_tick_is_one_calibration_due_not_one_a_tick(cell):
    status = _status_of(cell, "fresh")
    window = Window(start=T0 + timedelta(hours=1), end=T0 + timedelta(hours=2), before_job="J2")

    def booked(booking_id: int, start: timedelta, run: int | None) -> RobotStatus:
        booking = BookingRecord(
            id=booking_id,
            robot="fresh",
            kind="calibration",
            state="booked",
            window=replace(window, start=T0 + start),
            start=T0 + start,
            deadline=window.end,
            duration=timedelta(minutes=10),
            reason="P(exceed) high",
            request_run_id=run,
        )
        return replace(status, booking=booking)

    watch = DueWatch()
    assert watch.changes(booked(1, timedelta(hours=1), None)) == []  # first sight: shown, not sent
    assert watch.changes(booked(2, timedelta(hours=1), None)) == []  # moved, same window
    (moved,) = watch.changes(booked(3, timedelta(hours=1, minutes=5), None))  # another window
    assert (moved.cause, moved.window_start) == ("booked", T0 + timedelta(hours=1, minutes=5))
    (forced,) = watch.changes(booked(4, timedelta(hours=1, minutes=5), 7))  # now a forced run
    assert forced.cause == "booked"
    assert watch.changes(replace(status, booking=None)) == []
    knock = AlertRecord(
        id=1, robot="fresh", kind="knock", at=T0, reason="collision", run_id=None, cleared_at=None
    )
    overrun = replace(knock, id=2, kind="overrun", reason="stopped before J2")
    (needed,) = watch.changes(replace(status, alerts=(knock, overrun)))  # overrun: no calibration
    assert (needed.cause, needed.reason, needed.window_start) == ("knock", "collision", None)
    assert watch.changes(replace(status, alerts=(knock, overrun))) == []  # still standing
