"""The ``Robot`` protocol: what the probing procedure needs from an arm, real or emulated.

Implemented by :class:`sim.emulator.Emulator` and :class:`service.drivers.ur.UrRobot`,
which import it from here; both pass the same contract tests. Also the values
that cross it (:class:`ControllerState`, :class:`ContactReading`) and what a plan
handed to :func:`calibration.probing.procedure.probe_contacts` provides (:class:`ContactPlan`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class ControllerState(enum.Enum):
    """What the robot's controller says about itself."""

    READY = "ready"
    PROTECTIVE_STOP = "protective_stop"
    EMERGENCY_STOP = "emergency_stop"
    DISCONNECTED = "disconnected"
    FAULT = "fault"


@dataclass(frozen=True, eq=False)
class ContactReading:
    """How a guarded approach ended.

    Attributes
    ----------
    contacted : bool
        True when the force crossed the threshold before the travel ran out.
    q_read : ndarray, shape (6,)
        Joint readings [rad] of the sensor sample that crossed the threshold
        (the last sample when there was no contact).
    wrench : ndarray, shape (6,)
        Force on the tool from its surroundings [N] and torque about the TCP
        [N m] of that sample, base frame, after the last tare.
    t : float
        Robot clock of that sample [s].
    travel : float
        Commanded travel along the direction when the move stopped [m].
    max_force : float
        Largest force magnitude seen during the move [N].
    """

    contacted: bool
    q_read: np.ndarray
    wrench: np.ndarray
    t: float
    travel: float
    max_force: float


@runtime_checkable
class Robot(Protocol):
    """A 6-joint arm with a wrist force-torque sensor, as the probing procedure needs it.

    Every motion is blocking. Arrays are in SI units, base frame; joint values
    are readings (``q_read``), never model angles. Motions raise
    :class:`~calibration.errors.ProtectiveStop` when the safety system stops
    the arm and :class:`~calibration.errors.RobotConnectionLost` when the link
    drops.
    """

    def state(self) -> ControllerState:
        """Return the controller's state (ready, protective stop, disconnected ...)."""
        ...

    def time(self) -> float:
        """Return the robot clock [s]."""
        ...

    def read_joints(self) -> np.ndarray:
        """Return the joint readings, shape (6,) [rad]."""
        ...

    def read_wrench(self) -> np.ndarray:
        """Return force on the tool [N] and torque about the TCP [N m], shape (6,), base frame."""
        ...

    def tare(self) -> None:
        """Zero the force-torque sensor at the current load (the probe's weight)."""
        ...

    def move_joints(self, q_read: np.ndarray, *, speed: float, acceleration: float) -> None:
        """Move in joint space to the readings ``q_read`` (6,) [rad], [rad/s], [rad/s^2]."""
        ...

    def approach(
        self, direction: np.ndarray, *, speed: float, force_threshold: float, max_travel: float
    ) -> ContactReading:
        """Move the TCP straight along ``direction`` (3,) until the force crosses the threshold.

        Keeps the orientation; ``speed`` [m/s], ``force_threshold`` [N],
        ``max_travel`` [m]. Stops at the contact and stays there.
        """
        ...

    def retract(self, offset_in_base: np.ndarray, *, speed: float) -> None:
        """Move the TCP straight by ``offset_in_base`` (3,) [m], keeping the orientation."""
        ...

    def stop(self) -> None:
        """Stop any motion and hold the current position."""
        ...

    def unlock_protective_stop(self) -> None:
        """Clear a protective stop so that the arm can move again."""
        ...

    def reconnect(self) -> None:
        """Re-establish the link to the controller; raise ``RobotConnectionLost`` if it fails."""
        ...


class ContactPlan(Protocol):
    """Planned contacts, e.g. :class:`calibration.design.sampler.ContactPoses` (read-only)."""

    @property
    def plate_index(self) -> np.ndarray:
        """Plate of each pose, shape (n_poses,), int."""
        ...

    @property
    def q(self) -> np.ndarray:
        """Model angles with the TCP on the calibration plane, shape (n_poses, 6) [rad]."""
        ...

    @property
    def approach(self) -> np.ndarray:
        """Unit approach direction (the inward normal), shape (n_poses, 3), base frame."""
        ...

    @property
    def in_visiting_order(self) -> bool:
        """True when the order of the poses is the route to drive."""
        ...
