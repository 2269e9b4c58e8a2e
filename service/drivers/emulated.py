"""A robot's emulated arm as one arm across commands and processes, kept in the store.

A robot with ``--driver sim`` has an arm in the MuJoCo emulator whose hidden
truth (the true offsets at time 0, their drift, the knocks it took) and clock
are rows of ``emulated_arms``. Each command opens the arm where the last one
left it: the emulated clock has run on with the wall clock in between (the
arm idling), so a later command sees the drift that happened since, and a
check after a calibration sees the same arm the calibration measured.

The truth is for the emulator and for verification (tests, the demo); the
calibration never reads it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from calibration.errors import InputError
from calibration.io.setup import CellSetup
from service.core.clock import Clock
from service.store.models import EmulatedArm, RobotRow
from sim.config import drift_config, emulator_config
from sim.drift import DriftConfig, Knock, offsets_at
from sim.emulator import Emulator

N_JOINTS = 6
# The first session of a new arm starts its clock here [s]: warm-up starts at 0.
START_TIME_S = 0.0


class ArmMissing(InputError):
    """A sim robot has no emulated arm in the store (added before revision 0003)."""


def drift_to_json(drift: DriftConfig) -> dict[str, Any]:
    """Return ``drift`` as a JSON object (floats, lists)."""
    out = asdict(drift)
    out["initial"] = list(drift.initial)
    out["thermal_plateau"] = list(drift.thermal_plateau)
    out["knocks"] = [{"time": k.time, "delta": list(k.delta)} for k in drift.knocks]
    return out


def drift_from_json(value: dict[str, Any]) -> DriftConfig:
    """Return the :class:`DriftConfig` stored by :func:`drift_to_json`."""
    knocks = tuple(
        Knock(float(k["time"]), tuple(float(d) for d in k["delta"])) for k in value["knocks"]
    )
    return DriftConfig(
        initial=tuple(float(v) for v in value["initial"]),
        thermal_plateau=tuple(float(v) for v in value["thermal_plateau"]),
        thermal_time_constant=float(value["thermal_time_constant"]),
        warmup_start=float(value["warmup_start"]),
        walk_std=float(value["walk_std"]),
        walk_interval=float(value["walk_interval"]),
        knocks=knocks,
        seed=int(value["seed"]),
    )


def create_arm(
    session: Session, robot: RobotRow, setup: CellSetup, true_offsets: np.ndarray, *, clock: Clock
) -> None:
    """Store a new emulated arm for ``robot``: ``true_offsets`` (6,) [rad] at time 0.

    The drift comes from the setup's ``[sim.drift]`` table (none: the offsets
    hold). Flushes, never commits.
    """
    values = np.asarray(true_offsets, dtype=float)
    if values.shape != (N_JOINTS,) or not np.all(np.isfinite(values)):
        raise InputError(f"robot {robot.name!r}", "true offsets must be 6 finite numbers [rad]")
    drift = drift_config(setup, values)
    session.add(
        EmulatedArm(
            robot_id=robot.id,
            drift=drift_to_json(drift),
            emulated_time_s=START_TIME_S,
            saved_at=clock(),
            sessions=0,
        )
    )
    session.flush()


def _arm_row(session: Session, robot: RobotRow) -> EmulatedArm:
    row = session.get(EmulatedArm, robot.id)
    if row is None:
        raise ArmMissing(
            f"robot {robot.name!r}", "has no emulated arm in the store; add the robot again"
        )
    return row


def emulated_now(row: EmulatedArm, now: datetime) -> float:
    """Return the arm's emulated clock at wall time ``now`` [s]: it runs on while idle."""
    idle = max((now - row.saved_at).total_seconds(), 0.0)
    return float(row.emulated_time_s) + idle


@dataclass(frozen=True)
class ArmState:
    """What the emulated arm hides right now (for verification, never for the calibration)."""

    emulated_time_s: float
    true_offsets: np.ndarray  # (6,) [rad]
    knocks: int


def arm_state(session: Session, robot: RobotRow, *, clock: Clock) -> ArmState:
    """Return the arm's clock and true offsets now."""
    row = _arm_row(session, robot)
    drift = drift_from_json(row.drift)
    t = emulated_now(row, clock())
    return ArmState(t, offsets_at(drift, t), len(drift.knocks))


def knock(session: Session, robot: RobotRow, delta: np.ndarray, *, clock: Clock) -> ArmState:
    """Knock the arm now: its true offsets step by ``delta`` (6,) [rad]. Flushes.

    The emulator's stand-in for a collision or a swapped motor.
    """
    values = np.asarray(delta, dtype=float)
    if values.shape != (N_JOINTS,) or not np.all(np.isfinite(values)):
        raise InputError("--delta", f"needs 6 finite numbers [rad], got {values.tolist()}")
    if not np.any(values):
        raise InputError("--delta", "a knock of zero on every joint changes nothing")
    row = _arm_row(session, robot)
    now = clock()
    t = emulated_now(row, now)
    drift = drift_from_json(row.drift)
    knocked = DriftConfig(
        **{
            **{f: getattr(drift, f) for f in drift.__dataclass_fields__},
            "knocks": (*drift.knocks, Knock(t, tuple(float(v) for v in values))),
        }
    )
    row.drift = drift_to_json(knocked)
    row.emulated_time_s, row.saved_at = t, now
    session.flush()
    return ArmState(t, offsets_at(knocked, t), len(knocked.knocks))


def replace_drift(session: Session, robot: RobotRow, drift: DriftConfig) -> None:
    """Give ``robot``'s arm the drift ``drift`` (its times from the arm's addition). Flushes.

    For an experiment set up in code (the demo's shift, the benchmark's): the
    arm's clock and session count are kept.
    """
    row = _arm_row(session, robot)
    row.drift = drift_to_json(drift)
    session.flush()


@contextmanager
def open_arm(
    sessions: sessionmaker[Session], robot_id: int, setup: CellSetup, *, clock: Clock
) -> Iterator[Emulator]:
    """Yield the robot's emulated arm, resumed at its clock now; save its clock afterwards.

    Loading and saving are two short transactions of their own, none is held
    while the arm moves. Each session draws its sensor noise from its own
    generator (the drift seed and the session count), so two checks do not
    repeat each other's noise. The clock is saved also when the block raises:
    the time the arm spent is spent.
    """
    with sessions.begin() as session:
        robot = session.get_one(RobotRow, robot_id)
        row = _arm_row(session, robot)
        drift = drift_from_json(row.drift)
        origin = emulated_now(row, clock())
        count = row.sessions
    rng = np.random.default_rng([drift.seed, count, 0x5A11])
    emulator = Emulator(setup, drift, rng, emulator_config(setup), time_origin=origin)
    try:
        yield emulator
    finally:
        with sessions.begin() as session:
            row = session.get_one(EmulatedArm, robot_id)
            row.emulated_time_s = origin + emulator.time()
            row.saved_at = clock()
            row.sessions = count + 1
