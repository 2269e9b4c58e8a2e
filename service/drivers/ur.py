"""The ``Robot`` protocol on a Universal Robots arm, over ur-rtde (``pip install 'zerocal[ur]'``).

Reading goes through ``RTDEReceiveInterface`` (port 30004), moving through
``RTDEControlInterface`` (ur-rtde uploads its own URScript), unlocking a
protective stop through the dashboard (29999). ur-rtde is imported only when
a driver is built without injected interfaces, with a clear error if missing.

The guarded approach: an asynchronous ``moveL`` to the end of the allowed
travel, then every RTDE sample (500 Hz on an e-Series) is read until the
force crosses the threshold, and ``stopL``. The contact reading is that
sample's joints, wrench and timestamp, read as one consistent set (the
timestamp and values read twice must agree), so the joints belong to the
force sample that crossed. The arm overshoots by the stop latency (a few
milliseconds of the approach speed) but the recorded joints do not.
(``moveUntilContact``/``toolContact`` stop on the controller's own contact
detection, whose force level cannot be set; they are not used.)

Nominal model: the controller's own kinematics, with its factory calibration
(``calibration.conf``) applied, is what its joint readings mean. Build the
cell setup from it (``zerocal ur-model HOST --family ur5e -o arm.urdf`` reads it
from the primary interface, :mod:`service.drivers.ur_primary`) and check it
with :meth:`UrRobot.model_deviation`; zerocal's offsets go on top of it.

Wrench convention: ``getActualTCPForce`` is the external force on the TCP and
the torque about it, base frame, as the protocol wants it. On a new arm,
check the sign once: pressing the tool down must read a negative z force.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from calibration.errors import ProtectiveStop, RobotConnectionLost, RobotError
from calibration.io.setup import CellSetup
from calibration.models.kinematics import check_joints, tcp_positions
from calibration.probing.robot import ContactReading, ControllerState
from service.drivers.errors import DriverUnavailable

log = logging.getLogger(__name__)

# Only what the driver reads: a short recipe keeps every sample small.
RECEIVE_VARIABLES = [
    "timestamp",
    "actual_q",
    "actual_TCP_pose",
    "actual_TCP_force",
    "robot_mode",
    "safety_mode",
    "safety_status_bits",
    "runtime_state",
]
SAFETY_NORMAL, SAFETY_REDUCED = 1, 2


@dataclass(frozen=True)
class UrOptions:
    """Rates, accelerations and waits of the driver.

    Attributes
    ----------
    frequency : float
        RTDE rate [Hz]: 500 on an e-Series, 125 on a CB-series.
    linear_acceleration : float
        Of ``moveL`` [m/s^2].
    stop_deceleration : float
        Of the ``stopL`` at a contact [m/s^2].
    poll_interval : float
        Sleep between reads of the receive interface [s] (wall time).
    stall_time : float
        Robot time without motion after which an approach counts as ended
        [s]; before the arm has started moving, a second.
    unlock_timeout : float
        Wall time to wait for a protective stop to clear [s].
    """

    frequency: float = 500.0
    linear_acceleration: float = 1.2
    stop_deceleration: float = 10.0
    poll_interval: float = 0.0002
    stall_time: float = 0.2
    unlock_timeout: float = 10.0


def _ur_rtde() -> tuple[ModuleType, ModuleType, ModuleType]:
    """Return the ur-rtde modules (receive, control, dashboard), or raise DriverUnavailable."""
    try:
        import dashboard_client
        import rtde_control
        import rtde_receive
    except ImportError as exc:
        raise DriverUnavailable("ur-rtde", "ur") from exc
    return rtde_receive, rtde_control, dashboard_client


class UrRobot:
    """A UR arm as a :class:`calibration.probing.robot.Robot`.

    Parameters
    ----------
    host : str
        The controller's address.
    receive, control, dashboard : optional
        Interfaces with ur-rtde's methods; built from ``host`` when omitted.
        Tests pass stand-ins here because no arm is connected.
    options : UrOptions, optional
    """

    def __init__(
        self,
        host: str,
        *,
        receive: Any = None,
        control: Any = None,
        dashboard: Any = None,
        options: UrOptions | None = None,
    ) -> None:
        self.host = host
        self.options = options or UrOptions()
        if receive is None or control is None or dashboard is None:
            rtde_receive, rtde_control, dashboard_client = _ur_rtde()
            try:
                if receive is None:
                    receive = rtde_receive.RTDEReceiveInterface(
                        host, self.options.frequency, RECEIVE_VARIABLES
                    )
                if control is None:
                    control = rtde_control.RTDEControlInterface(host, self.options.frequency)
                if dashboard is None:
                    dashboard = dashboard_client.DashboardClient(host)
                    dashboard.connect()
            except RuntimeError as exc:
                raise RobotConnectionLost(f"cannot connect to {host}: {exc}") from exc
        self.receive, self.control, self.dashboard = receive, control, dashboard

    # -- reading --------------------------------------------------------------
    def state(self) -> ControllerState:
        """Return the controller's state from the RTDE safety fields."""
        try:
            if not self.receive.isConnected():
                return ControllerState.DISCONNECTED
            if self.receive.isEmergencyStopped():
                return ControllerState.EMERGENCY_STOP
            if self.receive.isProtectiveStopped():
                return ControllerState.PROTECTIVE_STOP
            if self.receive.getSafetyMode() not in (SAFETY_NORMAL, SAFETY_REDUCED):
                return ControllerState.FAULT
        except RuntimeError:
            return ControllerState.DISCONNECTED
        return ControllerState.READY

    def time(self) -> float:
        """Return the controller's clock (RTDE ``timestamp``) [s]."""
        return float(self._read("getTimestamp"))

    def read_joints(self) -> np.ndarray:
        """Return the joint readings, shape (6,) [rad]."""
        return np.array(self._read("getActualQ"), dtype=float)

    def read_wrench(self) -> np.ndarray:
        """Return the TCP wrench (force [N], torque [N m]), base frame, shape (6,)."""
        return np.array(self._read("getActualTCPForce"), dtype=float)

    def tare(self) -> None:
        """Zero the force-torque sensor, then wait for a sample taken after it."""
        self._ready()
        self._call("zeroFtSensor")
        self._wait_samples(2)

    # -- moving ---------------------------------------------------------------
    def move_joints(self, q_read: np.ndarray, *, speed: float, acceleration: float) -> None:
        """Move in joint space (``moveJ``) to the readings ``q_read`` (6,) [rad].

        Returns once the receive interface has samples taken after the move
        ended: the control interface answers when the controller is done, and
        the RTDE stream, read by another thread, can still hold an earlier one.
        """
        target = check_joints(np.asarray(q_read, dtype=float)[None], "q_read")[0]
        self._ready()
        if not self._call("moveJ", target.tolist(), speed, acceleration):
            self._refused("moveJ")
        self._wait_samples(2)

    def approach(
        self, direction: np.ndarray, *, speed: float, force_threshold: float, max_travel: float
    ) -> ContactReading:
        """Move the TCP along ``direction`` (3,) until the force crosses the threshold."""
        unit = np.asarray(direction, dtype=float)
        unit = unit / np.linalg.norm(unit)
        self._ready()
        start_pose = np.array(self._read("getActualTCPPose"), dtype=float)
        target = np.concatenate([start_pose[:3] + unit * max_travel, start_pose[3:]])
        accel = self.options.linear_acceleration
        if not self._call("moveL", target.tolist(), speed, accel, True):
            self._refused("moveL")
        peak, last_t, still_since, travel_before, moved = 0.0, None, 0.0, -1.0, False
        while True:
            t, q, wrench, pose = self._sample()
            if t == last_t:
                time.sleep(self.options.poll_interval)
                continue
            last_t = t
            if self.receive.isProtectiveStopped():
                raise ProtectiveStop("the controller stopped the arm during an approach")
            magnitude = float(np.linalg.norm(wrench[:3]))
            peak = max(peak, magnitude)
            travel = float((pose[:3] - start_pose[:3]) @ unit)
            if magnitude > force_threshold:
                self._call("stopL", self.options.stop_deceleration)
                return ContactReading(True, q, wrench, t, travel, peak)
            if abs(travel - travel_before) > 1e-7:
                moved = travel_before >= 0.0
                still_since, travel_before = t, travel
            elif t - still_since > (self.options.stall_time if moved else 1.0):
                # The move has ended (or the arm stands still) without a contact.
                self._call("stopL", self.options.stop_deceleration)
                return ContactReading(False, q, wrench, t, travel, peak)

    def retract(self, offset_in_base: np.ndarray, *, speed: float) -> None:
        """Move the TCP straight by ``offset_in_base`` (3,) [m] with ``moveL``.

        Returns, as :meth:`move_joints` does, with samples taken after the move.
        """
        self._ready()
        pose = np.array(self._read("getActualTCPPose"), dtype=float)
        pose[:3] += np.asarray(offset_in_base, dtype=float)
        if not self._call("moveL", pose.tolist(), speed, self.options.linear_acceleration):
            self._refused("moveL")
        self._wait_samples(2)

    def stop(self) -> None:
        """Stop any motion (``stopL`` and ``stopJ``)."""
        self._call("stopL", self.options.stop_deceleration)
        self._call("stopJ", 2.0)

    def close(self) -> None:
        """Disconnect the control, receive and dashboard interfaces; a failure is logged."""
        for name in ("control", "receive", "dashboard"):
            disconnect = getattr(getattr(self, name), "disconnect", None)
            if disconnect is None:
                continue
            try:
                disconnect()
            except RuntimeError as exc:  # the link may already be gone: say so, go on
                log.warning("%s: disconnecting the %s interface failed: %s", self.host, name, exc)

    def unlock_protective_stop(self) -> None:
        """Unlock through the dashboard, wait for it to clear, restart the control script."""
        try:
            self.dashboard.unlockProtectiveStop()
        except RuntimeError as exc:
            raise RobotConnectionLost(f"dashboard: {exc}") from exc
        deadline = time.monotonic() + self.options.unlock_timeout
        while self.receive.isProtectiveStopped():
            if time.monotonic() > deadline:
                raise ProtectiveStop("the protective stop did not clear (wait 5 s after it)")
            time.sleep(0.01)
        # A protective stop ends the URScript that ur-rtde's control runs.
        self._call("reuploadScript")

    def reconnect(self) -> None:
        """Reconnect the receive and control interfaces; raise if the controller is gone."""
        try:
            self.receive.reconnect()
            self.control.reconnect()
            if not self.dashboard.isConnected():
                self.dashboard.connect()
        except RuntimeError as exc:
            raise RobotConnectionLost(f"reconnect to {self.host} failed: {exc}") from exc
        if not (self.receive.isConnected() and self.control.isConnected()):
            raise RobotConnectionLost(f"reconnect to {self.host} failed")

    def model_deviation(self, setup: CellSetup, q_read: np.ndarray) -> float:
        """Return the largest TCP distance [m] between the setup's model and the controller's.

        ``q_read`` (n, 6) [rad]; the controller's forward kinematics with the
        setup's TCP. Sub-micrometre means the setup is the controller's model.
        """
        q_read = check_joints(q_read, "q_read")
        tcp = np.concatenate([setup.probe.tcp_in_flange, np.zeros(3)]).tolist()
        theirs = np.array([self._call("getForwardKinematics", q.tolist(), tcp)[:3] for q in q_read])
        ours = tcp_positions(setup.robot, q_read, setup.probe.tcp_in_flange)
        return float(np.max(np.linalg.norm(theirs - ours, axis=1)))

    # -- helpers --------------------------------------------------------------
    def _read(self, getter: str) -> Any:
        try:
            if not self.receive.isConnected():
                raise RobotConnectionLost(f"RTDE receive link to {self.host} is down")
            return getattr(self.receive, getter)()
        except RuntimeError as exc:
            raise RobotConnectionLost(f"RTDE receive: {exc}") from exc

    def _call(self, method: str, *args: Any) -> Any:
        try:
            return getattr(self.control, method)(*args)
        except RuntimeError as exc:
            raise RobotConnectionLost(f"RTDE control {method}: {exc}") from exc

    def _sample(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """Return one RTDE sample's (timestamp, q, wrench, TCP pose), read consistently."""
        for _ in range(20):
            first = [self._read(g) for g in ("getTimestamp", "getActualQ", "getActualTCPForce")]
            pose = self._read("getActualTCPPose")
            again = [self._read(g) for g in ("getTimestamp", "getActualQ", "getActualTCPForce")]
            if first == again:
                t, q, wrench = first
                return float(t), np.array(q), np.array(wrench), np.array(pose)
        raise RobotError("RTDE samples change faster than they can be read")

    def _wait_samples(self, count: int) -> None:
        seen, last = 0, self._read("getTimestamp")
        deadline = time.monotonic() + 1.0
        while seen < count and time.monotonic() < deadline:
            time.sleep(self.options.poll_interval)
            now = self._read("getTimestamp")
            if now != last:
                seen, last = seen + 1, now

    def _ready(self) -> None:
        state = self.state()
        if state is ControllerState.DISCONNECTED:
            raise RobotConnectionLost(f"no RTDE link to {self.host}")
        if state is ControllerState.PROTECTIVE_STOP:
            raise ProtectiveStop("the arm is protective-stopped; unlock it first")
        if state is not ControllerState.READY:
            raise RobotError(f"the controller is not ready: {state.value}")

    def _refused(self, command: str) -> None:
        state = self.state()
        if state is ControllerState.PROTECTIVE_STOP:
            raise ProtectiveStop(f"{command} ended in a protective stop")
        if state is ControllerState.DISCONNECTED:
            raise RobotConnectionLost(f"{command}: the link dropped")
        raise RobotError(f"the controller refused {command} (state {state.value})")
