"""The ``CalibrationDueEventType`` event: a calibration newly booked, or newly needed.

Emitted when the refresh (:mod:`service.opcua.server`) sees in a robot's status

- a calibration booked that was not booked before (the scheduler books
  anew at every tick, moving the booking: the same window and request is the
  same booking), with the window it is booked into; or
- a new standing ``no_window`` alert (no idle window holds the calibration
  before it is due) or a new ``knock`` alert (a collision or a replaced joint
  reported, or a knock the filter detected: a calibration is requested), with
  the booked window's start if a calibration is booked, else null.

What stands when the server first sees a robot (at its start, or when the
robot is added) is shown by the variables, not sent as events. Each event
goes out twice: from the Server object (where clients usually subscribe;
``SourceNode`` is the robot object) and from the robot object itself, for a
client that subscribes to one robot. Plain events: asyncua implements no
alarms and conditions (no acknowledgement).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

from asyncua import Node, Server, ua
from asyncua.server.event_generator import EventGenerator

from service.runs.status import RobotStatus
from service.store.models import AlertKind, RunKind

EVENT_TYPE = "CalibrationDueEventType"
# Severity (1..1000, OPC UA Part 5): a booking is news, an alert needs an operator.
SEVERITY = {"booked": 300, AlertKind.NO_WINDOW.value: 700, AlertKind.KNOCK.value: 800}
NEEDS = (AlertKind.NO_WINDOW.value, AlertKind.KNOCK.value)


@dataclass(frozen=True, kw_only=True)
class Due:
    """A calibration that became due for ``robot``: booked, or needed (an alert)."""

    robot: str
    cause: str  # "booked", "no_window" or "knock"
    reason: str
    window_start: datetime | None

    @property
    def message(self) -> str:
        """Return the event's message, in words."""
        if self.cause == "booked":
            start = self.window_start.isoformat() if self.window_start else "?"
            return f"calibration of {self.robot} booked in the window starting {start}"
        return f"{self.robot} needs a calibration ({self.cause} alert)"


@dataclass
class DueWatch:
    """Remembers each robot's booked calibration and standing alerts; tells what is new."""

    _booked: dict[str, tuple[datetime, int | None] | None] = field(default_factory=dict)
    _alerts: dict[str, set[int]] = field(default_factory=dict)

    def changes(self, status: RobotStatus) -> list[Due]:
        """Return what became due in ``status`` since the robot's last status (none at first)."""
        booking = status.booking
        calibration = (
            booking if booking is not None and booking.kind == RunKind.CALIBRATION else None
        )
        key = (
            None if calibration is None else (calibration.window.start, calibration.request_run_id)
        )
        window_start = None if calibration is None else calibration.window.start
        standing = {a.id: a for a in status.alerts if a.kind in NEEDS}
        first = status.name not in self._alerts
        seen = self._alerts.get(status.name, set())
        booked_before = self._booked.get(status.name)
        self._booked[status.name] = key
        self._alerts[status.name] = set(standing)
        if first:
            return []
        out = [
            Due(robot=status.name, cause=a.kind, reason=a.reason, window_start=window_start)
            for i, a in sorted(standing.items())
            if i not in seen
        ]
        if calibration is not None and key != booked_before:
            out.append(
                Due(
                    robot=status.name,
                    cause="booked",
                    reason=calibration.reason,
                    window_start=window_start,
                )
            )
        return out


async def declare_event_type(server: Server, idx: int) -> Node:
    """Declare ``CalibrationDueEventType`` (Robot, Reason, WindowStart) in namespace ``idx``."""
    return await server.create_custom_event_type(
        idx,
        EVENT_TYPE,
        ua.ObjectIds.BaseEventType,
        [
            ("Robot", ua.VariantType.String),
            ("Reason", ua.VariantType.String),
            ("WindowStart", ua.VariantType.DateTime),
        ],
    )


class DueEmitter:
    """Sends :class:`Due` events from the Server object and from each robot's object."""

    def __init__(self, server: Server, event_type: Node) -> None:
        self.server = server
        self.event_type = event_type
        self._everywhere: EventGenerator | None = None
        self._robots: dict[str, tuple[Node, EventGenerator]] = {}

    async def add_robot(self, name: str, node: Node) -> None:
        """Let robot ``name`` (object ``node``) emit its events."""
        if self._everywhere is None:
            self._everywhere = await self.server.get_event_generator(self.event_type)
        generator = await self.server.get_event_generator(self.event_type, node.nodeid)
        self._robots[name] = (node, generator)

    async def emit(self, due: Due) -> None:
        """Send ``due`` from the Server object and from its robot's object."""
        node, own = self._robots[due.robot]
        assert self._everywhere is not None  # made with the first robot
        for generator in (self._everywhere, own):
            event = generator.event
            event.SourceNode = node.nodeid
            event.SourceName = due.robot
            event.Severity = SEVERITY[due.cause]
            event.Robot = due.robot
            event.Reason = due.reason
            event.WindowStart = due.window_start
            await generator.trigger(message=due.message)
