"""What a probing run recorded: the contacts, the failed poses, and the error of an unusable run.

Made by :func:`calibration.probing.procedure.probe_contacts`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import TYPE_CHECKING

import numpy as np

from calibration.errors import IKFailed, ProbingError, ZerocalError
from calibration.io.samples import ContactSamples
from calibration.models.kinematics import tcp_pose_jacobian

if TYPE_CHECKING:
    from calibration.io.setup import CellSetup
    from calibration.probing.robot import ContactReading

# The phases of a pose's cell time, in the order of ProbingResult.phase_time's columns.
PHASES = ("transit", "fast approach", "slow approach", "confirm", "retract")


class PhaseClock:
    """Splits a pose's robot time over :data:`PHASES`, from the robot's clock [s]."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self.clock = clock
        self.times = np.zeros(len(PHASES))
        self.mark = 0.0

    def begin(self) -> None:
        """Start a pose: every phase at zero, from the clock now."""
        self.times = np.zeros(len(PHASES))
        self.mark = self.clock()

    def lap(self, phase: str) -> None:
        """Add the time since the last lap to ``phase`` (one of :data:`PHASES`)."""
        now = self.clock()
        self.times[PHASES.index(phase)] += now - self.mark
        self.mark = now


@dataclass(frozen=True, kw_only=True)
class ProbingProgress:
    """One finished pose, for a progress callback.

    ``q_read``, ``wrench`` (flange frame, as in :class:`ProbingResult`) and
    ``t`` are the contact just recorded at this pose, None when the pose
    failed: a caller can keep each contact as it comes (the service's store
    does, so a run that dies half-way keeps what it measured).
    """

    pose_index: int
    n_poses: int
    recorded: int
    failed: int
    cell_time: float  # [s] robot time spent on this pose
    plate_index: int | None = None
    q_read: np.ndarray | None = None  # (6,) [rad]
    wrench: np.ndarray | None = None  # (6,) [N, N m]
    t: float | None = None  # robot clock [s]


@dataclass(frozen=True)
class PoseFailure:
    """A planned pose that produced no sample, and why."""

    pose_index: int
    error: ZerocalError


@dataclass(frozen=True, eq=False, kw_only=True)
class ProbingResult:
    """Contacts recorded by :func:`probe_contacts`.

    Attributes
    ----------
    pose_index : ndarray, shape (n_contacts,), int
        The planned pose each contact came from.
    plate_index : ndarray, shape (n_contacts,), int
    q_read : ndarray, shape (n_contacts, 6)
        Joint readings of the sensor sample that crossed the threshold [rad].
    wrench : ndarray, shape (n_contacts, 6)
        Force on the tool [N] and torque about the TCP [N m] at that sample,
        flange frame (rotated with the nominal model at ``q_read + offsets``).
    t : ndarray, shape (n_contacts,)
        Robot clock of each contact [s].
    height : ndarray, shape (n_contacts,)
        Contact height above the expected calibration plane in the nominal
        model [m]: the model error the calibration will remove.
    cell_time : ndarray, shape (n_attempted,)
        Robot time per attempted pose: transit, approach and retract [s].
    phase_time : ndarray, shape (n_attempted, 5)
        ``cell_time`` split over the phases of :data:`PHASES`
        (transit, fast approach, slow approach, confirm, retract) [s]; a row
        sums to its ``cell_time`` (NaN where that is NaN). The time of a
        failed pose after its last finished phase (the retract or recovery)
        counts as retract. Empty (0, 5) when not recorded.
    failures : tuple of PoseFailure
    aborted : ZerocalError or None
        The robot error that ended the run early, if any.
    """

    pose_index: np.ndarray
    plate_index: np.ndarray
    q_read: np.ndarray
    wrench: np.ndarray
    t: np.ndarray
    height: np.ndarray
    cell_time: np.ndarray
    phase_time: np.ndarray = field(default_factory=lambda: np.zeros((0, len(PHASES))))
    failures: tuple[PoseFailure, ...] = field(default=())
    aborted: ZerocalError | None = None

    def __len__(self) -> int:
        return len(self.pose_index)

    def raise_for_failure(self) -> None:
        """Raise the error that makes this run unusable; return when it is usable.

        A run aborted by the robot raises that :class:`RobotError` itself
        (protective stop, connection lost, unstable emulation), even when some
        contacts were made before. A run without any contact raises the
        failures' own kind: :class:`~calibration.errors.IKFailed` when no pose
        had a stand-off, else :class:`NoContactRecorded` (a ProbingError).

        Raises
        ------
        RobotError, IKFailed, NoContactRecorded
        """
        if self.aborted is not None:
            raise self.aborted
        if len(self) or not self.failures:
            return
        if all(isinstance(f.error, IKFailed) for f in self.failures):
            raise IKFailed(
                f"no contact recorded: none of the {len(self.failures)} poses can be "
                f"approached; the first: pose {self.failures[0].pose_index}: "
                f"{self.failures[0].error}"
            )
        raise NoContactRecorded(self.failures)

    def to_samples(self, time_origin: datetime | None = None) -> ContactSamples:
        """Return the contacts as :class:`ContactSamples`; times from ``time_origin`` (UTC)."""
        times = None
        if time_origin is not None:
            times = tuple(time_origin + timedelta(seconds=float(s)) for s in self.t)
        return ContactSamples(
            plate_index=self.plate_index.copy(),
            q_read=self.q_read.copy(),
            wrench=self.wrench.copy(),
            times=times,
        )


class NoContactRecorded(ProbingError):
    """Every pose of a probing run failed its touch: no contact was recorded.

    Attributes
    ----------
    failures : tuple of PoseFailure
        Why each pose failed.
    """

    def __init__(self, failures: tuple[PoseFailure, ...]) -> None:
        self.failures = failures
        kinds = Counter(type(f.error).__name__ for f in failures)
        counts = ", ".join(f"{name} {count}" for name, count in kinds.most_common())
        first = failures[0]
        super().__init__(
            first.pose_index,
            f"no contact recorded, all {len(failures)} poses failed ({counts}); "
            f"the first: {first.error}",
        )


def progress_after(
    k: int,
    n: int,
    rows: list[tuple[int, int, ContactReading, float]],
    failures: list[PoseFailure],
    cell_time: float,
    recorded: tuple[int, ContactReading, np.ndarray] | None = None,
) -> ProbingProgress:
    """Return the progress after pose ``k``; ``recorded``: (plate, reading, flange wrench)."""
    if recorded is None:
        return ProbingProgress(
            pose_index=k, n_poses=n, recorded=len(rows), failed=len(failures), cell_time=cell_time
        )
    plate, reading, wrench = recorded
    return ProbingProgress(
        pose_index=k,
        n_poses=n,
        recorded=len(rows),
        failed=len(failures),
        cell_time=cell_time,
        plate_index=plate,
        q_read=reading.q_read.copy(),
        wrench=wrench,
        t=float(reading.t),
    )


def build_result(
    setup: CellSetup,
    rows: list[tuple[int, int, ContactReading, float]],
    offsets: np.ndarray,
    times: tuple[list[float], list[np.ndarray]],
    failures: list[PoseFailure],
    aborted: ZerocalError | None,
) -> ProbingResult:
    """Return the frozen result of a run's rows (pose, plate, reading, height).

    Wrenches are rotated into the flange frame with the nominal model at
    ``q_read + offsets`` (6,).

    ``times``: the cell time of each attempted pose [s] and its split over :data:`PHASES`.
    """
    cell_time, phase_time = times
    q_read = np.array([r.q_read for _, _, r, _ in rows]).reshape(-1, 6)
    wrench_base = np.array([r.wrench for _, _, r, _ in rows]).reshape(-1, 6)
    wrench = wrench_in_flange(setup, q_read + offsets, wrench_base)
    return ProbingResult(
        pose_index=np.array([k for k, _, _, _ in rows], dtype=int),
        plate_index=np.array([plate for _, plate, _, _ in rows], dtype=int),
        q_read=q_read,
        wrench=wrench,
        t=np.array([r.t for _, _, r, _ in rows], dtype=float),
        height=np.array([h for _, _, _, h in rows], dtype=float),
        cell_time=np.array(cell_time, dtype=float),
        phase_time=np.array(phase_time, dtype=float).reshape(-1, len(PHASES)),
        failures=tuple(failures),
        aborted=aborted,
    )


def wrench_in_flange(setup: CellSetup, q_model: np.ndarray, wrench_base: np.ndarray) -> np.ndarray:
    """Return wrenches (n, 6) rotated from the base into the flange frame at ``q_model`` (n, 6)."""
    wrench = np.empty_like(wrench_base)
    if len(wrench_base):
        _, rot, _ = tcp_pose_jacobian(setup.robot, q_model, setup.probe.tcp_in_flange)
        # base -> flange: R^T v, row-wise
        wrench[:, :3] = np.einsum("nji,nj->ni", rot, wrench_base[:, :3])
        wrench[:, 3:] = np.einsum("nji,nj->ni", rot, wrench_base[:, 3:])
    return wrench
