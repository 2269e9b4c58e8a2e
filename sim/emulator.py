"""The emulated cell: a MuJoCo arm with hidden true offsets behind the ``Robot`` protocol.

The emulated controller runs at its sensing rate (500 Hz e-Series, 125 Hz
CB-series) over 1 ms physics steps (:class:`sim.arm.Arm`). It plans with the
nominal model at its own readings, as a real controller does with its
kinematics, and never sees the true offsets. Motions are iterators of
set-points, one per tick: the blocking Robot methods run them to the end, a
controller front end (the RTDE server) steps them with :meth:`Emulator.step`.

Verification only (a real cell cannot do this): :meth:`Emulator.true_offsets`,
:meth:`Emulator.true_tcp`, :meth:`Emulator.true_tcp_error`, :meth:`Emulator.true_plates`,
:meth:`Emulator.probe_in_contact`, :meth:`Emulator.true_joint_angles`,
:meth:`Emulator.live_tcp`.

The hidden truth cannot be changed from outside: the physics (MuJoCo model
and data) and the arm are private, every accessor returns a copy marked
read-only or a frozen value, and a controller front end has public methods
for what it needs (:attr:`Emulator.period`, :meth:`Emulator.commanded_joints`,
:meth:`Emulator.zero_ft_sensor`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from calibration.errors import ProtectiveStop, RobotConnectionLost
from calibration.io.setup import CellSetup, Plate
from calibration.probing.robot import ContactReading, ControllerState
from sim import mjcf
from sim.arm import Arm, EmulatorConfig, read_only
from sim.drift import DriftConfig, constant
from sim.errors import SimulationUnstable
from sim.faults import (
    ConnectionLossFault,
    Fault,
    ForceSpikeFault,
    NumericalFault,
    ObstacleFault,
    PlateMissingFault,
    ProtectiveStopFault,
)
from sim.motion import LinePath, Trapezoid, line_path

__all__ = ["HOME", "Emulator", "EmulatorConfig", "TickSample"]

HOME = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)  # [rad] folded above the base
CONTACT_HOLD = 0.02  # [s] the arm comes to rest against the surface after a crossing
_DONE = object()  # end marker of a set-point iterator


@dataclass(frozen=True, eq=False)
class TickSample:
    """One controller tick as the controller reports it.

    Attributes
    ----------
    t : float
        Emulated time of the sensor sample [s].
    q_read : ndarray, shape (6,)
        Joint readings belonging to the sample [rad].
    wrench : ndarray, shape (6,)
        Tared force on the tool [N] and torque about the TCP [N m], base frame.
    moving : bool
        A motion is still running after this tick.
    """

    t: float
    q_read: np.ndarray
    wrench: np.ndarray
    moving: bool


class Emulator:
    """The emulated cell, implementing :class:`calibration.probing.robot.Robot`.

    Parameters
    ----------
    setup : CellSetup
        Robot model, probe and plates; the MJCF is generated from it.
    offsets : ndarray, shape (6,), or DriftConfig
        The hidden true offsets [rad] (``q_read = q_true - offsets``), fixed or
        drifting with the emulated time.
    rng : numpy.random.Generator
        Source of the sensor noise.
    config : EmulatorConfig, optional
    q_start : ndarray, shape (6,), optional
        Initial joint readings [rad]; :data:`HOME` by default.
    time_origin : float
        Emulated time at start [s]; drift is evaluated at ``time_origin + t``.
    """

    def __init__(
        self,
        setup: CellSetup,
        offsets: np.ndarray | DriftConfig,
        rng: np.random.Generator,
        config: EmulatorConfig | None = None,
        *,
        q_start: np.ndarray | None = None,
        time_origin: float = 0.0,
    ) -> None:
        self._setup = setup
        self._config = config or EmulatorConfig()
        self._drift = offsets if isinstance(offsets, DriftConfig) else constant(offsets)
        start = np.asarray(HOME if q_start is None else q_start, dtype=float)
        self._arm = Arm(setup, self._drift, rng, self._config, start, time_origin)
        self._model, self._data = self._arm.model, self._arm.data
        self._state = ControllerState.READY
        self._faults: list[tuple[Fault, int]] = []
        self._approaches = 0
        self._motion: Iterator[None] | None = None
        self._travel = 0.0
        self._permanent_loss = False

    # -- what the emulator was built with (frozen values) -------------------
    @property
    def setup(self) -> CellSetup:
        """The cell setup the emulator was built from (the nominal cell, not the truth)."""
        return self._setup

    @property
    def config(self) -> EmulatorConfig:
        """The realism options (a frozen value)."""
        return self._config

    @property
    def drift(self) -> DriftConfig:
        """How the hidden offsets evolve (a frozen value; verification only)."""
        return self._drift

    @property
    def period(self) -> float:
        """The controller tick [s]: one sensor sample per period (1 / sensing rate, rounded)."""
        return self._arm.period

    # -- verification only ------------------------------------------------
    def true_offsets(self) -> np.ndarray:
        """Return the hidden true offsets now, shape (6,) [rad], a read-only copy."""
        return read_only(self._arm.true_offsets())

    def true_joint_angles(self) -> np.ndarray:
        """Return the motor angles now (model angles of the real arm), shape (6,) [rad].

        A read-only copy; verification only (the encoders give these minus the offsets).
        """
        return read_only(self._arm.qpos())

    def live_tcp(self) -> np.ndarray:
        """Return the real probe centre of the latest sensor sample, shape (3,) [m], base frame.

        MuJoCo computes a step's site frames with its sensors, from the state
        before the step's integration. A read-only copy; verification only.
        """
        return read_only(self._arm.tcp_site())

    def true_tcp(self, q_read: np.ndarray) -> np.ndarray:
        """Return the real probe centre (n, 3) [m] at readings ``q_read`` (n, 6) [rad].

        Unloaded (no compliance deflection); link and frame errors included.
        Verification only.
        """
        return read_only(self._arm.true_tcp(q_read))

    def true_plates(self) -> tuple[Plate, ...]:
        """Return the plates where they really are (the setup's with ``[sim.plates]`` applied).

        Frozen values with read-only arrays; verification only (a real cell
        knows only the setup's).
        """
        return tuple(
            replace(plate, point=read_only(plate.point), normal=read_only(plate.normal))
            for plate in mjcf.true_plates(self._setup, self._config.scene)
        )

    def true_tcp_error(self, offsets_estimate: np.ndarray, q_read: np.ndarray) -> float:
        """Return the RMS TCP error [m] of the nominal model at ``q_read + offsets_estimate``.

        ``q_read``: (n, 6) readings over the workspace [rad], compared with
        where the real probe is at those readings. Verification only.
        """
        return self._arm.true_tcp_error(offsets_estimate, q_read)

    def probe_in_contact(self) -> bool:
        """Return True when a probe geom touches anything (verification only)."""
        return self._arm.probe_in_contact()

    # -- the Robot protocol -----------------------------------------------
    def state(self) -> ControllerState:
        """Return the emulated controller's state."""
        return self._state

    def time(self) -> float:
        """Return the emulated clock [s] since the emulator started."""
        return self._arm.time

    def read_joints(self) -> np.ndarray:
        """Return the encoder readings of the latest sample, shape (6,) [rad]."""
        self._require_link()
        return self._arm.encoder(self._arm.sample_q)

    def read_wrench(self) -> np.ndarray:
        """Return the tared wrench on the tool of the latest sample, base frame, shape (6,)."""
        self._require_link()
        return self._arm.wrench()

    def tare(self) -> None:
        """Zero the sensor at the mean raw reading over a few ticks of holding still."""
        self._require_ready()
        raw = np.zeros(6)
        for _ in range(5):
            self._tick()
            raw += self._arm.raw_wrench()
        self._arm.bias = raw / 5

    def zero_ft_sensor(self) -> None:
        """Zero the sensor at the latest raw sample, at once (UR's ``zeroFtSensor``)."""
        self._require_link()
        self._arm.bias = self._arm.raw_wrench()

    def commanded_joints(self) -> np.ndarray:
        """Return the controller's joint set-point (in readings), shape (6,) [rad], a copy."""
        return read_only(self._arm.q_cmd)

    def move_joints(
        self, q_read: np.ndarray, *, speed: float = 1.0, acceleration: float = 1.4
    ) -> None:
        """Move in joint space, all joints on one trapezoidal profile, then settle."""
        self.begin_joint_move(q_read, speed=speed, acceleration=acceleration)
        self._finish()

    def approach(
        self,
        direction: np.ndarray,
        *,
        speed: float = 0.002,
        force_threshold: float = 5.0,
        max_travel: float = 0.02,
    ) -> ContactReading:
        """Move straight along ``direction`` until the tared force exceeds the threshold.

        On the crossing the set-point stops where it is: the servo then holds
        the probe against the surface with about the force it had.
        """
        if force_threshold <= 0:
            raise ValueError(f"force_threshold must be positive, got {force_threshold}")
        unit = np.asarray(direction, dtype=float)
        norm = float(np.linalg.norm(unit)) if unit.shape == (3,) else 0.0
        if not (math.isfinite(norm) and norm > 1e-9):
            raise ValueError(f"direction must be a non-zero 3-vector, got {direction}")
        self.begin_linear_move(unit / norm * max_travel, speed=speed, approach=True)
        peak, threshold2 = 0.0, force_threshold**2
        while self._motion is not None:
            magnitude2 = self._advance()
            peak = max(peak, magnitude2)
            if magnitude2 > threshold2:
                self.halt()
                crossing = (
                    self._arm.encoder(self._arm.sample_q),
                    self._arm.wrench(),
                    self._arm.sample_t,
                )
                for _ in range(max(1, round(CONTACT_HOLD / self._arm.period))):
                    peak = max(peak, self._advance())
                return ContactReading(True, *crossing, self._travel, math.sqrt(peak))
        last = self._arm.encoder(self._arm.sample_q), self._arm.wrench(), self._arm.sample_t
        return ContactReading(False, *last, max_travel, math.sqrt(peak))

    def retract(self, offset_in_base: np.ndarray, *, speed: float = 0.05) -> None:
        """Move the TCP straight by ``offset_in_base`` [m], unguarded but force-limited."""
        if float(np.linalg.norm(offset_in_base)) < 1e-9:
            return
        self.begin_linear_move(offset_in_base, speed=speed)
        self._finish()

    def stop(self) -> None:
        """Hold the current position."""
        self._require_link()
        self._motion = None
        self._arm.hold_here()
        if self._state is ControllerState.READY:
            for _ in self._settle():
                self._guarded_tick()

    def unlock_protective_stop(self) -> None:
        """Clear a protective stop (the real arm needs the dashboard and a 5 s wait)."""
        self._require_link()
        if self._state is ControllerState.PROTECTIVE_STOP:
            self._state = ControllerState.READY

    def reconnect(self) -> None:
        """Restore the link after a connection loss, unless the loss is permanent."""
        if self._state is not ControllerState.DISCONNECTED:
            return
        if self._permanent_loss:
            raise RobotConnectionLost("emulated controller does not answer (permanent loss)")
        self._state = ControllerState.READY

    def advance(self, duration: float) -> None:
        """Let ``duration`` [s] of emulated time pass with the arm holding still.

        Not part of the Robot protocol: the emulator's stand-in for the hours
        between calibrations. Short spans are simulated; from a second on the
        clock jumps and the arm is re-settled on its set-point at the new true
        offsets (at rest, the servo would get it there).
        """
        self._require_ready()
        if duration < 0:
            raise ValueError(f"duration must be non-negative, got {duration}")
        if duration < 1.0:
            self._hold(duration)
            return
        self._arm.jump(duration)
        self._hold(2 * self._arm.period)

    # -- tick by tick (for a controller front end such as the RTDE server) ----
    def begin_joint_move(
        self, q_read: np.ndarray, *, speed: float = 1.0, acceleration: float = 1.4
    ) -> None:
        """Start a joint move to the readings ``q_read`` (6,) [rad]; :meth:`step` runs it."""
        self._require_ready()
        target = np.asarray(q_read, dtype=float)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise ValueError(f"q_read must be 6 finite values, got {target}")
        if not self._setup.robot.within_limits(target[None])[0]:
            raise ValueError(f"joint target {np.round(target, 4)} is outside the joint limits")
        if speed <= 0 or acceleration <= 0:
            raise ValueError("speed and acceleration must be positive")
        self._motion = self._joint_setpoints(target, speed, acceleration)

    def begin_linear_move(
        self, offset_in_base: np.ndarray, *, speed: float, approach: bool = False
    ) -> None:
        """Start a straight TCP move by ``offset_in_base`` (3,) [m] at ``speed`` [m/s].

        ``approach``: the move is a guarded approach, so armed faults fire on it.
        """
        self._require_ready()
        offset = np.asarray(offset_in_base, dtype=float)
        distance = float(np.linalg.norm(offset)) if offset.shape == (3,) else 0.0
        if not (math.isfinite(distance) and 0 < distance <= 0.5 and 0 < speed <= 0.25):
            raise ValueError(
                "need a 3-vector offset of (0, 0.5] m and a speed of (0, 0.25] m/s, got "
                f"{offset_in_base} and {speed}"
            )
        path = line_path(self._setup, self._arm.q_cmd, offset / distance, distance)
        if path is None:
            raise ProtectiveStop("straight-line move through a singularity or out of reach")
        faults = self._due_faults() if approach else []
        self._motion = self._line_setpoints(path, distance, speed, faults)

    def step(self) -> TickSample:
        """Run one controller tick of the current motion (or hold); return its sample."""
        self._advance()
        arm = self._arm
        moving = self._motion is not None
        q_read, wrench = read_only(arm.encoder(arm.sample_q)), read_only(arm.wrench())
        return TickSample(arm.sample_t, q_read, wrench, moving)

    def halt(self) -> None:
        """Drop the current motion; the set-point stays where it is."""
        self._motion = None
        self._arm.freeze_setpoint()

    @property
    def moving(self) -> bool:
        """True while a motion is running."""
        return self._motion is not None

    # -- faults -------------------------------------------------------------
    def inject(self, fault: Fault) -> None:
        """Arm a fault (see :mod:`sim.faults` for what each one leads to)."""
        m = self._model
        if isinstance(fault, PlateMissingFault):
            geom = m.geom(mjcf.plate_geom_name(self._setup.plates[fault.plate].name)).id
            m.geom_contype[geom] = m.geom_conaffinity[geom] = 0
            m.geom_rgba[geom, 3] = 0.1
        elif isinstance(fault, ObstacleFault):
            body = m.body(mjcf.FAULT_OBSTACLE)
            self._data.mocap_pos[body.mocapid[0]] = fault.center
            geom = m.geom(mjcf.FAULT_OBSTACLE).id
            # MuJoCo filters by body first (the OR of its geoms' bits): set both.
            m.geom_contype[geom] = m.geom_conaffinity[geom] = 1
            m.body_contype[body.id] = m.body_conaffinity[body.id] = 1
        elif isinstance(fault, NumericalFault):
            self._data.qvel[self._arm.dofadr[0]] = np.nan
        else:
            self._faults.append((fault, self._approaches + fault.approach))

    def _due_faults(self) -> list[Fault]:
        """Return the approach faults for this approach and count it."""
        due = [f for f, k in self._faults if k == self._approaches]
        self._faults = [(f, k) for f, k in self._faults if k != self._approaches]
        self._approaches += 1
        return due

    def _fire(self, faults: list[Fault], travel: float) -> None:
        """Trigger the faults whose travel has come."""
        for fault in list(faults):
            if getattr(fault, "after_travel", 0.0) > travel:
                continue
            faults.remove(fault)
            if isinstance(fault, ProtectiveStopFault):
                self._halt(ControllerState.PROTECTIVE_STOP)
                raise ProtectiveStop("safety system stopped the arm (injected fault)")
            if isinstance(fault, ConnectionLossFault):
                self._permanent_loss = fault.permanent
                self._halt(ControllerState.DISCONNECTED)
                raise RobotConnectionLost("emulated controller stopped answering (injected fault)")
            if isinstance(fault, ForceSpikeFault):
                self._arm.spike_next(np.asarray(fault.force))

    def _halt(self, state: ControllerState) -> None:
        """Stop the arm where it is (the controller's own stop) and enter ``state``."""
        self._state = state
        self._motion = None
        self._arm.hold_here()
        for _ in self._settle():
            self._tick()

    # -- the controller -----------------------------------------------------
    def _require_link(self) -> None:
        if self._state is ControllerState.DISCONNECTED:
            raise RobotConnectionLost("emulated controller is not connected")
        if self._state is ControllerState.FAULT:
            raise SimulationUnstable(self.time(), "the emulation failed earlier")

    def _require_ready(self) -> None:
        self._require_link()
        if self._state is ControllerState.PROTECTIVE_STOP:
            raise ProtectiveStop("the arm is protective-stopped; unlock it first")

    def _joint_setpoints(
        self, target: np.ndarray, speed: float, acceleration: float
    ) -> Iterator[None]:
        """Set the joint set-point tick by tick along a synchronised trapezoid, then settle."""
        arm = self._arm
        start, delta = arm.q_cmd.copy(), target - arm.q_cmd
        span = float(np.max(np.abs(delta)))
        profile = Trapezoid(span, speed, acceleration)
        for i in range(1, math.ceil(profile.duration / arm.period) + 1):
            arm.q_cmd = start + profile.covered(i * arm.period) / span * delta
            yield
        arm.q_cmd = target.copy()
        yield from self._settle()

    def _line_setpoints(
        self, path: LinePath, distance: float, speed: float, faults: list[Fault]
    ) -> Iterator[None]:
        """Set the joint set-point tick by tick along a straight line, then settle."""
        arm = self._arm
        profile = Trapezoid(distance, speed, self._config.linear_acceleration)
        self._travel = 0.0
        for i in range(1, math.ceil(profile.duration / arm.period) + 1):
            self._travel = profile.covered(i * arm.period)
            arm.q_cmd = path.at(self._travel)
            self._fire(faults, self._travel)
            yield
        yield from self._settle()

    def _settle(self) -> Iterator[None]:
        """Hold until the arm is on its set-point, at most ``settle_time``."""
        for _ in range(max(1, round(self._config.settle_time / self._arm.period))):
            yield
            if self._arm.settled():
                return

    def _advance(self) -> float:
        """Move the current motion on by one tick; return the squared force [N^2]."""
        self._require_link()
        try:
            if self._motion is not None and next(self._motion, _DONE) is _DONE:
                self._motion = None
            return self._guarded_tick()
        except (ProtectiveStop, RobotConnectionLost):
            self._motion = None
            raise

    def _finish(self) -> None:
        """Run the current motion to its end."""
        while self._motion is not None:
            self._advance()

    def _hold(self, duration: float) -> float:
        """Hold the set-point for ``duration`` [s]; return the peak squared force [N^2]."""
        peak = 0.0
        for _ in range(max(1, round(duration / self._arm.period))):
            peak = max(peak, self._guarded_tick())
        return peak

    def _guarded_tick(self) -> float:
        """Run one tick under the force limit; return the squared tared force [N^2]."""
        self._tick()
        force = self._arm.force()
        magnitude2 = float(force @ force)
        if magnitude2 > self._config.force_limit**2 and self._arm.probe_in_contact():
            self._halt(ControllerState.PROTECTIVE_STOP)
            raise ProtectiveStop(f"contact force over the {self._config.force_limit:.0f} N limit")
        return magnitude2

    def _tick(self) -> None:
        """Run one arm tick; a physics failure leaves the emulator in FAULT for good."""
        try:
            self._arm.tick()
        except SimulationUnstable:
            self._state = ControllerState.FAULT
            self._motion = None
            raise
