"""Faults the emulator produces on demand, each with the error it must lead to.

Inject with :meth:`sim.emulator.Emulator.inject`. Faults tied to an approach
fire on the ``approach``-th guarded approach after injection (0: the next
one), once the commanded travel reaches ``after_travel``. What the probing
procedure reports for each:

=====================  =================================================
fault                  outcome
=====================  =================================================
ProtectiveStopFault    ``ProtectiveStop``: run aborted, arm unlocked and retracted
ConnectionLossFault    ``RobotConnectionLost``: run aborted, reconnected and retracted
                       (a permanent loss leaves the arm where it stopped)
ForceSpikeFault        ``UnconfirmedContact``: that pose skipped
PlateMissingFault      ``ContactNotDetected``: every pose on that plate skipped
ObstacleFault          ``EarlyContact``: that pose skipped
NumericalFault         ``SimulationUnstable``: run aborted (emulator only)
=====================  =================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OBSTACLE_HALF_SIZE = 0.01  # [m] the fault obstacle is a 20 mm cube


@dataclass(frozen=True)
class ProtectiveStopFault:
    """The safety system stops the arm during an approach (e.g. a joint torque limit)."""

    approach: int = 0
    after_travel: float = 0.0


@dataclass(frozen=True)
class ConnectionLossFault:
    """The link to the controller drops during an approach; the arm halts.

    ``permanent``: reconnecting fails too.
    """

    approach: int = 0
    after_travel: float = 0.0
    permanent: bool = False


@dataclass(frozen=True)
class ForceSpikeFault:
    """One force-sensor sample jumps by ``force`` [N], base frame (electrical noise, a tug)."""

    approach: int = 0
    after_travel: float = 0.001
    force: tuple[float, float, float] = (0.0, 0.0, 40.0)


@dataclass(frozen=True)
class PlateMissingFault:
    """Plate ``plate`` (index into the setup) is not there: nothing to touch."""

    plate: int = 0


@dataclass(frozen=True)
class ObstacleFault:
    """A 20 mm cube appears with its centre at ``center`` [m], base frame, axes of the base."""

    center: tuple[float, float, float]


@dataclass(frozen=True)
class NumericalFault:
    """Corrupts the physics state with NaN: only to test the step guard."""


Fault = (
    ProtectiveStopFault
    | ConnectionLossFault
    | ForceSpikeFault
    | PlateMissingFault
    | ObstacleFault
    | NumericalFault
)


def obstacle_before_contact(
    tcp_at_contact: np.ndarray, approach: np.ndarray, radius: float, early_by: float
) -> ObstacleFault:
    """Return an obstacle the probe tip meets ``early_by`` [m] before the planned contact.

    Parameters
    ----------
    tcp_at_contact : ndarray, shape (3,)
        Probe centre at the planned contact, base frame [m].
    approach : ndarray, shape (3,)
        Unit approach direction, base frame.
    radius : float
        Probe radius [m].
    early_by : float
        How far before the planned contact the tip meets the cube's surface [m].

    The cube is axis-aligned, centred under the probe tip along the base
    axis nearest the approach, so the tip meets the middle of a face.
    """
    approach = np.asarray(approach, dtype=float)
    touch = np.asarray(tcp_at_contact, dtype=float) - approach / np.linalg.norm(approach) * early_by
    axis = int(np.argmax(np.abs(approach)))
    center = touch.copy()
    center[axis] += np.sign(approach[axis]) * (radius + OBSTACLE_HALF_SIZE)
    return ObstacleFault(center=(float(center[0]), float(center[1]), float(center[2])))
