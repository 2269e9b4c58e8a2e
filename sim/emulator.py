"""The emulated cell: a MuJoCo arm with hidden true offsets behind the ``Robot`` protocol.

The physics runs at the scene's timestep (1 ms); the emulated controller runs
at its sensing rate (500 Hz e-Series, 125 Hz CB-series): once per tick it sets
the servo targets, steps the physics, and takes one sensor sample. MuJoCo
computes the sensors of a step from the state *before* its integration, so a
sample's joint readings are taken from that pre-step state (ECOSYSTEM.md).

The controller plans with the nominal model at its own readings, as a real
controller does with its kinematics; it never sees the true offsets. The
servo targets in MuJoCo are model angles: ``qpos = q_read + offsets(t)``.

Verification only (a real cell cannot do this): :meth:`Emulator.true_offsets`,
:meth:`Emulator.true_tcp`, :meth:`Emulator.true_tcp_error`,
:meth:`Emulator.probe_in_contact`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from calibration.errors import ProtectiveStop, RobotConnectionLost, SimulationUnstable
from calibration.kinematics import tcp_positions
from calibration.probing import ContactReading, RobotState
from calibration.setup import CellSetup
from sim import mjcf
from sim.drift import DriftConfig, constant, offsets_at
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

MAX_JOINT_SPEED = 10.0  # [rad/s] guard on the norm of all joint rates: the physics went wrong
DRIFT_PERIOD = 0.01  # [s] drifting offsets are re-evaluated this often
HOME = (0.0, -1.57, 1.57, -1.57, -1.57, 0.0)  # [rad] folded above the base


@dataclass(frozen=True)
class EmulatorConfig:
    """Options of the emulated cell; each realism term is off when zero/False.

    Attributes
    ----------
    sensing_rate : float
        Controller rate [Hz]: 500 (e-Series) or 125 (CB-series).
    encoder_noise : float
        Standard deviation of the joint readings [rad] (a UR encoder: ~1e-5).
    encoder_quantum : float
        Resolution of the joint readings [rad] (e.g. 2 pi / 2**20).
    force_noise : float
        Standard deviation of each force component [N].
    force_limit : float
        Contact force that trips a protective stop [N] (UR's default: 150 N).
    linear_acceleration : float
        Ramp of straight-line moves [m/s^2].
    settle_time : float
        Hold after a move before it returns [s].
    scene : SceneOptions
        Contact stiffness, joint compliance, link-length errors, obstacles.
    """

    sensing_rate: float = 500.0
    encoder_noise: float = 0.0
    encoder_quantum: float = 0.0
    force_noise: float = 0.0
    force_limit: float = 150.0
    linear_acceleration: float = 1.0
    settle_time: float = 0.02
    scene: mjcf.SceneOptions = field(default_factory=mjcf.SceneOptions)

    def __post_init__(self) -> None:
        if self.sensing_rate <= 0 or self.sensing_rate > 1.0 / self.scene.timestep:
            raise ValueError(f"sensing_rate must be in (0, 1/timestep], got {self.sensing_rate}")
        if min(self.encoder_noise, self.encoder_quantum, self.force_noise) < 0:
            raise ValueError("noise levels and the quantum must be non-negative")


class Emulator:
    """The emulated cell, implementing :class:`calibration.probing.Robot`.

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
        self.setup = setup
        self.config = config or EmulatorConfig()
        self.drift = offsets if isinstance(offsets, DriftConfig) else constant(offsets)
        self.rng = rng
        self.time_origin = float(time_origin)
        d = self.drift
        steady = not (any(d.thermal_plateau) or d.walk_std > 0 or d.knocks)
        self._fixed_offsets = np.asarray(d.initial, dtype=float) if steady else None
        self._drift_slot, self._drift_value = -1, np.zeros(6)
        self.model = m = mjcf.build_model(setup, self.config.scene)
        self.data = mujoco.MjData(m)
        self._scratch = mujoco.MjData(m)
        names = setup.robot.joint_names
        self._qadr = np.array([m.joint(n).qposadr[0] for n in names])
        self._dofadr = np.array([m.joint(n).dofadr[0] for n in names])
        self._act = np.array([m.actuator(f"{n}_servo").id for n in names])
        force, torque = m.sensor(mjcf.FT_FORCE).adr[0], m.sensor(mjcf.FT_TORQUE).adr[0]
        self._force_adr, self._torque_adr = slice(force, force + 3), slice(torque, torque + 3)
        self._ft_site = m.site(mjcf.FT_SITE).id
        self._tcp_site = m.site(mjcf.TCP_SITE).id
        self._probe_geoms = {m.geom("probe_tip").id, m.geom("probe_shaft").id}
        self._steps = max(1, round(1.0 / (self.config.sensing_rate * m.opt.timestep)))
        self._period = self._steps * float(m.opt.timestep)
        self._bias = np.zeros(6)
        self._spike = np.zeros(3)  # sensor-frame force added to one sample ...
        self._spike_tick = -1  # ... this one
        self._ticks = 0
        self._state = RobotState.READY
        self._faults: list[tuple[Fault, int]] = []
        self._approaches = 0
        self._permanent_loss = False
        self._warnings = int(self.data.warning.number.sum())
        self._q_cmd = np.asarray(HOME if q_start is None else q_start, dtype=float).copy()
        self._q_prev = self._q_cmd
        self._lead = np.array(mjcf.SERVO_KV) / np.array(mjcf.SERVO_KP)
        self._sample_q = self._q_cmd + self.true_offsets()  # motor angles of the sample
        self._sample_t = 0.0
        self.data.qpos[self._qadr] = self._sample_q
        mujoco.mj_forward(m, self.data)
        self._tick()

    # -- verification only ------------------------------------------------
    def true_offsets(self) -> np.ndarray:
        """Return the hidden true offsets now, shape (6,) [rad] (verification only)."""
        if self._fixed_offsets is not None:
            return self._fixed_offsets
        # Drift is slow: evaluate it once per DRIFT_PERIOD of emulated time.
        now = self.time_origin + self.data.time
        slot = int(now / DRIFT_PERIOD)
        if slot != self._drift_slot:
            self._drift_slot, self._drift_value = slot, offsets_at(self.drift, now)
        return self._drift_value

    def true_tcp(self, q_read: np.ndarray) -> np.ndarray:
        """Return the real probe centre (n, 3) [m] at readings ``q_read`` (n, 6) [rad].

        Unloaded (no compliance deflection); link errors included. Verification only.
        """
        q_read = np.atleast_2d(np.asarray(q_read, dtype=float))
        scratch, out = self._scratch, np.empty((len(q_read), 3))
        offsets = self.true_offsets()
        for row, q in enumerate(q_read):
            scratch.qpos[:] = 0.0
            scratch.qpos[self._qadr] = q + offsets
            mujoco.mj_kinematics(self.model, scratch)
            out[row] = scratch.site_xpos[self._tcp_site]
        return out

    def true_tcp_error(self, offsets_estimate: np.ndarray, q_read: np.ndarray) -> float:
        """Return the RMS TCP error [m] of the nominal model at ``q_read + offsets_estimate``.

        ``q_read``: (n, 6) readings over the workspace [rad], compared with
        where the real probe is at those readings. Verification only.
        """
        q_read = np.atleast_2d(np.asarray(q_read, dtype=float))
        estimate = np.asarray(offsets_estimate, dtype=float)
        model_tcp = tcp_positions(
            self.setup.robot, q_read + estimate, self.setup.probe.tcp_in_flange
        )
        error = self.true_tcp(q_read) - model_tcp
        return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))

    def probe_in_contact(self) -> bool:
        """Return True when a probe geom touches anything (verification only)."""
        d = self.data
        for i in range(d.ncon):
            if {int(d.contact.geom1[i]), int(d.contact.geom2[i])} & self._probe_geoms:
                return True
        return False

    # -- the Robot protocol -----------------------------------------------
    def state(self) -> RobotState:
        """Return the emulated controller's state."""
        return self._state

    def time(self) -> float:
        """Return the emulated clock [s] since the emulator started."""
        return float(self.data.time)

    def read_joints(self) -> np.ndarray:
        """Return the encoder readings of the latest sample, shape (6,) [rad]."""
        self._require_link()
        return self._encoder(self._sample_q)

    def read_wrench(self) -> np.ndarray:
        """Return the tared wrench on the tool of the latest sample, base frame, shape (6,)."""
        self._require_link()
        return self._wrench()

    def tare(self) -> None:
        """Zero the sensor at the mean raw reading over a few ticks of holding still."""
        self._require_ready()
        raw = np.zeros(6)
        for _ in range(5):
            self._tick()
            d = self.data
            raw[:3] += d.sensordata[self._force_adr]
            raw[3:] += d.sensordata[self._torque_adr]
        self._bias = raw / 5

    def move_joints(
        self, q_read: np.ndarray, *, speed: float = 1.0, acceleration: float = 1.4
    ) -> None:
        """Move in joint space, all joints on one trapezoidal profile, then settle."""
        self._require_ready()
        target = np.asarray(q_read, dtype=float)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            raise ValueError(f"q_read must be 6 finite values, got {target}")
        if not self.setup.robot.within_limits(target[None])[0]:
            raise ValueError(f"joint target {np.round(target, 4)} is outside the joint limits")
        if speed <= 0 or acceleration <= 0:
            raise ValueError("speed and acceleration must be positive")
        start, delta = self._q_cmd.copy(), target - self._q_cmd
        span = float(np.max(np.abs(delta)))
        profile = Trapezoid(span, speed, acceleration)
        ticks = math.ceil(profile.duration / self._period)
        for i in range(1, ticks + 1):
            fraction = profile.covered(i * self._period) / span
            self._q_cmd = start + fraction * delta
            self._guarded_tick()
        self._q_cmd = target.copy()
        self._hold(self.config.settle_time)

    def approach(
        self,
        direction: np.ndarray,
        *,
        speed: float = 0.002,
        force_threshold: float = 5.0,
        max_travel: float = 0.02,
    ) -> ContactReading:
        """Move straight along ``direction`` until the tared force exceeds the threshold.

        On the crossing the set-point stops where it is; the servo lag keeps
        the probe pressed with about the threshold force.
        """
        self._require_ready()
        if force_threshold <= 0:
            raise ValueError(f"force_threshold must be positive, got {force_threshold}")
        path = self._path(direction, max_travel, speed)
        faults = self._due_faults()
        profile = Trapezoid(max_travel, speed, self.config.linear_acceleration)
        ticks = math.ceil(profile.duration / self._period)
        peak, threshold2 = 0.0, force_threshold**2
        for i in range(1, ticks + 1):
            travel = profile.covered(i * self._period)
            self._q_cmd = path.at(travel)
            self._fire(faults, travel)
            magnitude2 = self._guarded_tick()
            peak = max(peak, magnitude2)
            if magnitude2 > threshold2:
                reading = self._reading(True, travel, 0.0)
                peak = max(peak, self._hold(0.02))
                return self._reading(True, travel, math.sqrt(peak), reading)
        peak = max(peak, self._hold(self.config.settle_time))
        return self._reading(False, max_travel, math.sqrt(peak))

    def retract(self, offset_in_base: np.ndarray, *, speed: float = 0.05) -> None:
        """Move the TCP straight by ``offset_in_base`` [m], unguarded but force-limited."""
        self._require_ready()
        offset = np.asarray(offset_in_base, dtype=float)
        distance = float(np.linalg.norm(offset))
        if distance < 1e-9:
            return
        path = self._path(offset / distance, distance, speed)
        profile = Trapezoid(distance, speed, self.config.linear_acceleration)
        for i in range(1, math.ceil(profile.duration / self._period) + 1):
            self._q_cmd = path.at(profile.covered(i * self._period))
            self._guarded_tick()
        self._hold(self.config.settle_time)

    def stop(self) -> None:
        """Hold the current position."""
        self._require_link()
        self._q_cmd = self._q_prev = self.data.qpos[self._qadr] - self.true_offsets()
        if self._state is RobotState.READY:
            self._hold(self.config.settle_time)

    def unlock_protective_stop(self) -> None:
        """Clear a protective stop (the real arm needs the dashboard and a 5 s wait)."""
        self._require_link()
        if self._state is RobotState.PROTECTIVE_STOP:
            self._state = RobotState.READY

    def reconnect(self) -> None:
        """Restore the link after a connection loss, unless the loss is permanent."""
        if self._state is not RobotState.DISCONNECTED:
            return
        if self._permanent_loss:
            raise RobotConnectionLost("emulated controller does not answer (permanent loss)")
        self._state = RobotState.READY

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
        d = self.data
        d.time += duration
        d.qvel[:] = 0.0
        d.qpos[self._qadr] = self._q_cmd + self.true_offsets()
        mujoco.mj_forward(self.model, d)
        self._q_prev = self._q_cmd
        self._hold(2 * self._period)

    # -- faults -------------------------------------------------------------
    def inject(self, fault: Fault) -> None:
        """Arm a fault (see :mod:`sim.faults` for what each one leads to)."""
        m = self.model
        if isinstance(fault, PlateMissingFault):
            geom = m.geom(mjcf.plate_geom_name(fault.plate)).id
            m.geom_contype[geom] = m.geom_conaffinity[geom] = 0
            m.geom_rgba[geom, 3] = 0.1
        elif isinstance(fault, ObstacleFault):
            body = m.body(mjcf.FAULT_OBSTACLE)
            self.data.mocap_pos[body.mocapid[0]] = fault.center
            geom = m.geom(mjcf.FAULT_OBSTACLE).id
            # MuJoCo filters by body first (the OR of its geoms' bits): set both.
            m.geom_contype[geom] = m.geom_conaffinity[geom] = 1
            m.body_contype[body.id] = m.body_conaffinity[body.id] = 1
        elif isinstance(fault, NumericalFault):
            self.data.qvel[self._dofadr[0]] = np.nan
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
                self._halt(RobotState.PROTECTIVE_STOP)
                raise ProtectiveStop("safety system stopped the arm (injected fault)")
            if isinstance(fault, ConnectionLossFault):
                self._permanent_loss = fault.permanent
                self._halt(RobotState.DISCONNECTED)
                raise RobotConnectionLost("emulated controller stopped answering (injected fault)")
            if isinstance(fault, ForceSpikeFault):
                rot = self.data.site_xmat[self._ft_site].reshape(3, 3)
                self._spike = -(rot.T @ np.asarray(fault.force, dtype=float))
                self._spike_tick = self._ticks + 1

    def _halt(self, state: RobotState) -> None:
        """Stop the arm where it is (the controller's own stop) and enter ``state``."""
        self._state = state
        self._q_cmd = self._q_prev = self.data.qpos[self._qadr] - self.true_offsets()
        for _ in range(max(1, round(self.config.settle_time / self._period))):
            self._tick()

    # -- the controller -----------------------------------------------------
    def _require_link(self) -> None:
        if self._state is RobotState.DISCONNECTED:
            raise RobotConnectionLost("emulated controller is not connected")
        if self._state is RobotState.FAULT:
            raise SimulationUnstable(self.time(), "the emulation failed earlier")

    def _require_ready(self) -> None:
        self._require_link()
        if self._state is RobotState.PROTECTIVE_STOP:
            raise ProtectiveStop("the arm is protective-stopped; unlock it first")

    def _path(self, direction: np.ndarray, travel: float, speed: float) -> LinePath:
        """Return the controller's joint path for a straight move, or raise."""
        unit = np.asarray(direction, dtype=float)
        norm = float(np.linalg.norm(unit)) if unit.shape == (3,) else 0.0
        if not (math.isfinite(norm) and norm > 1e-9):
            raise ValueError(f"direction must be a non-zero 3-vector, got {direction}")
        if not (0 < travel <= 0.5 and 0 < speed <= 0.25):
            raise ValueError(
                f"need 0 < travel <= 0.5 m and 0 < speed <= 0.25 m/s: {travel}, {speed}"
            )
        path = line_path(self.setup, self._q_cmd, unit / norm, travel)
        if path is None:
            raise ProtectiveStop("straight-line move through a singularity or out of reach")
        return path

    def _encoder(self, qpos: np.ndarray) -> np.ndarray:
        """Return the readings the encoders give for motor angles ``qpos`` (6,)."""
        q = qpos - self.true_offsets()
        if self.config.encoder_noise > 0:
            q = q + self.rng.normal(0.0, self.config.encoder_noise, 6)
        if self.config.encoder_quantum > 0:
            q = np.round(q / self.config.encoder_quantum) * self.config.encoder_quantum
        return q

    def _force(self) -> np.ndarray:
        """Return the latest sample's tared force of the arm on the probe, sensor frame."""
        force = self.data.sensordata[self._force_adr] - self._bias[:3]
        if self._ticks == self._spike_tick:
            force = force + self._spike
        if self.config.force_noise > 0:
            force = force + self.rng.normal(0.0, self.config.force_noise, 3)
        return force

    def _wrench(self) -> np.ndarray:
        """Return the latest sample's force on the tool and torque about the TCP, base frame."""
        d = self.data
        rot = d.site_xmat[self._ft_site].reshape(3, 3)
        # The sensor gives what the arm exerts on the probe; the surroundings
        # exert the opposite once the probe's weight is tared away.
        force = -(rot @ self._force())
        torque = -(rot @ (d.sensordata[self._torque_adr] - self._bias[3:]))
        lever = d.site_xpos[self._ft_site] - d.site_xpos[self._tcp_site]
        return np.concatenate([force, torque + np.cross(lever, force)])

    def _reading(
        self, contacted: bool, travel: float, peak: float, at: ContactReading | None = None
    ) -> ContactReading:
        """Return a reading of the latest sample (or ``at``'s values with a new peak)."""
        if at is not None:
            return ContactReading(contacted, at.q_read, at.wrench, at.t, travel, peak)
        return ContactReading(
            contacted, self._encoder(self._sample_q), self._wrench(), self._sample_t, travel, peak
        )

    def _hold(self, duration: float) -> float:
        """Hold the set-point for ``duration`` [s]; return the peak squared force [N^2]."""
        peak = 0.0
        for _ in range(max(1, round(duration / self._period))):
            peak = max(peak, self._guarded_tick())
        return peak

    def _guarded_tick(self) -> float:
        """Run one tick under the force limit; return the squared tared force [N^2]."""
        self._tick()
        force = self._force()
        magnitude2 = float(force @ force)
        if magnitude2 > self.config.force_limit**2 and self.probe_in_contact():
            self._halt(RobotState.PROTECTIVE_STOP)
            raise ProtectiveStop(f"contact force over the {self.config.force_limit:.0f} N limit")
        return magnitude2

    def _tick(self) -> None:
        """Set the servo targets, step the physics one tick, keep the sample's state."""
        m, d = self.model, self.data
        self._ticks += 1
        # Velocity feed-forward through the position servo: kp (ctrl - q) - kv qdot
        # with ctrl = q_cmd + kv / kp * qdot_cmd is a PD servo without lag.
        velocity = (self._q_cmd - self._q_prev) / self._period
        self._q_prev = self._q_cmd
        d.ctrl[self._act] = self._q_cmd + self.true_offsets() + self._lead * velocity
        if self._steps > 1:
            mujoco.mj_step(m, d, self._steps - 1)
        self._sample_q = d.qpos[self._qadr].copy()
        self._sample_t = float(d.time)
        mujoco.mj_step(m, d)
        self._check_physics()

    def _check_physics(self) -> None:
        """Raise ``SimulationUnstable`` on any MuJoCo warning, NaN or runaway speed."""
        d = self.data
        warnings = int(d.warning.number.sum())
        speed2 = float(d.qvel @ d.qvel)
        problem = ""
        if warnings != self._warnings:
            counts = d.warning.number
            problem = "MuJoCo warning " + ", ".join(
                mujoco.mjtWarning(i).name for i in np.flatnonzero(counts)
            )
        elif not speed2 < MAX_JOINT_SPEED**2:  # also catches NaN
            problem = f"joint speeds of {math.sqrt(speed2):.3g} rad/s (or NaN)"
        if problem:
            self._warnings = warnings
            self._state = RobotState.FAULT
            raise SimulationUnstable(float(d.time), problem)
