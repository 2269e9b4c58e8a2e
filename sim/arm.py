"""The emulated arm: MuJoCo physics, servos, encoders and wrist sensor, and the hidden truth.

:class:`Arm` knows the true offsets and the true geometry; the controller in
:mod:`sim.emulator` sees only what the sensors give. One :meth:`Arm.tick` is
one controller period: the servo targets are set, the physics is stepped, and
the sensor sample is kept together with the joint angles it belongs to (MuJoCo
computes a step's sensors from the state before its integration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from calibration.io.setup import CellSetup
from calibration.models.kinematics import tcp_positions
from sim import mjcf
from sim.drift import DriftConfig, offsets_at
from sim.errors import SimulationUnstable

MAX_JOINT_SPEED = 10.0  # [rad/s] guard on the norm of all joint rates: the physics went wrong
DRIFT_PERIOD = 0.01  # [s] drifting offsets are re-evaluated this often


def read_only(values: np.ndarray) -> np.ndarray:
    """Return a copy of ``values`` that cannot be written to (the truth stays inside)."""
    out = np.array(values, dtype=float, copy=True)
    out.setflags(write=False)
    return out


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
        Longest hold after a move before it returns [s]; it returns earlier
        once every joint is within ``settle_tolerance`` of its set-point.
    settle_tolerance : float
        [rad]
    scene : SceneOptions
        Contact stiffness, joint compliance, link-length errors, obstacles.
    """

    sensing_rate: float = 500.0
    encoder_noise: float = 0.0
    encoder_quantum: float = 0.0
    force_noise: float = 0.0
    force_limit: float = 150.0
    linear_acceleration: float = 1.0
    settle_time: float = 0.1
    settle_tolerance: float = 2e-6
    scene: mjcf.SceneOptions = field(default_factory=mjcf.SceneOptions)

    def __post_init__(self) -> None:
        if self.sensing_rate <= 0 or self.sensing_rate > 1.0 / self.scene.timestep:
            raise ValueError(f"sensing_rate must be in (0, 1/timestep], got {self.sensing_rate}")
        if min(self.encoder_noise, self.encoder_quantum, self.force_noise) < 0:
            raise ValueError("noise levels and the quantum must be non-negative")


class Arm:
    """Physics and sensors of the emulated arm.

    ``q_cmd`` is the controller's joint set-point in readings; the servo
    targets are model angles ``q_cmd + offsets(t)``. The servo is MuJoCo's
    position actuator fed with a velocity lead (``kv / kp * qdot_cmd``), which
    makes it a PD servo that tracks a moving set-point without lag.
    """

    def __init__(
        self,
        setup: CellSetup,
        drift: DriftConfig,
        rng: np.random.Generator,
        config: EmulatorConfig,
        q_start: np.ndarray,
        time_origin: float,
    ) -> None:
        self.setup, self.drift, self.rng, self.config = setup, drift, rng, config
        self.time_origin = float(time_origin)
        steady = not (any(drift.thermal_plateau) or drift.walk_std > 0 or drift.knocks)
        self._fixed_offsets = read_only(np.asarray(drift.initial)) if steady else None
        self._drift_slot, self._drift_value = -1, np.zeros(6)
        self.model = m = mjcf.build_model(setup, config.scene)
        self.data = mujoco.MjData(m)
        self._scratch = mujoco.MjData(m)
        names = setup.robot.joint_names
        self.qadr = np.array([m.joint(n).qposadr[0] for n in names])
        self.dofadr = np.array([m.joint(n).dofadr[0] for n in names])
        self._act = np.array([m.actuator(f"{n}_servo").id for n in names])
        force, torque = m.sensor(mjcf.FT_FORCE).adr[0], m.sensor(mjcf.FT_TORQUE).adr[0]
        self._force_adr, self._torque_adr = slice(force, force + 3), slice(torque, torque + 3)
        self.ft_site = m.site(mjcf.FT_SITE).id
        self._tcp_site = m.site(mjcf.TCP_SITE).id
        self._probe_geoms = {m.geom("probe_tip").id, m.geom("probe_shaft").id}
        self.steps = max(1, round(1.0 / (config.sensing_rate * m.opt.timestep)))
        self.period = self.steps * float(m.opt.timestep)
        self.bias = np.zeros(6)  # tare: raw force and torque, sensor frame
        self.spike = np.zeros(3)  # sensor-frame force added to one sample ...
        self.spike_tick = -1  # ... this one
        self.ticks = 0
        self._warnings = int(self.data.warning.number.sum())
        self.q_cmd = np.asarray(q_start, dtype=float).copy()
        self._q_prev = self.q_cmd
        self._lead = np.array(mjcf.SERVO_KV) / np.array(mjcf.SERVO_KP)
        self.sample_q = self.q_cmd + self.true_offsets()  # motor angles of the sample
        self.sample_t = 0.0
        self.data.qpos[self.qadr] = self.sample_q
        mujoco.mj_forward(m, self.data)
        self.tick()

    @property
    def time(self) -> float:
        """Emulated time [s]."""
        return float(self.data.time)

    def true_offsets(self) -> np.ndarray:
        """Return the hidden true offsets now, shape (6,) [rad] (read-only, not a copy)."""
        if self._fixed_offsets is not None:
            return self._fixed_offsets
        # Drift is slow: evaluate it once per DRIFT_PERIOD of emulated time.
        now = self.time_origin + self.data.time
        slot = int(now / DRIFT_PERIOD)
        if slot != self._drift_slot:
            self._drift_slot, self._drift_value = slot, read_only(offsets_at(self.drift, now))
        return self._drift_value

    def qpos(self) -> np.ndarray:
        """Return the motor angles now, shape (6,) [rad] (a copy)."""
        return self.data.qpos[self.qadr].copy()

    def tcp_site(self) -> np.ndarray:
        """Return the probe centre's site position of the latest sample, shape (3,) [m]."""
        return self.data.site_xpos[self._tcp_site].copy()

    def true_tcp(self, q_read: np.ndarray) -> np.ndarray:
        """Return the real probe centre (n, 3) [m] at readings ``q_read`` (n, 6), unloaded."""
        q_read = np.atleast_2d(np.asarray(q_read, dtype=float))
        scratch, out = self._scratch, np.empty((len(q_read), 3))
        offsets = self.true_offsets()
        for row, q in enumerate(q_read):
            scratch.qpos[:] = 0.0
            scratch.qpos[self.qadr] = q + offsets
            mujoco.mj_kinematics(self.model, scratch)
            out[row] = scratch.site_xpos[self._tcp_site]
        return out

    def true_tcp_error(self, offsets_estimate: np.ndarray, q_read: np.ndarray) -> float:
        """Return the RMS distance [m] between the model at ``q_read + estimate`` and the truth."""
        q_read = np.atleast_2d(np.asarray(q_read, dtype=float))
        estimate = np.asarray(offsets_estimate, dtype=float)
        model = tcp_positions(self.setup.robot, q_read + estimate, self.setup.probe.tcp_in_flange)
        error = self.true_tcp(q_read) - model
        return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))

    def probe_in_contact(self) -> bool:
        """Return True when a probe geom touches anything."""
        d = self.data
        for i in range(d.ncon):
            if {int(d.contact.geom1[i]), int(d.contact.geom2[i])} & self._probe_geoms:
                return True
        return False

    def encoder(self, qpos: np.ndarray) -> np.ndarray:
        """Return the readings the encoders give for motor angles ``qpos`` (6,)."""
        q = qpos - self.true_offsets()
        if self.config.encoder_noise > 0:
            q = q + self.rng.normal(0.0, self.config.encoder_noise, 6)
        if self.config.encoder_quantum > 0:
            q = np.round(q / self.config.encoder_quantum) * self.config.encoder_quantum
        return q

    def force(self) -> np.ndarray:
        """Return the latest sample's tared force of the arm on the probe, sensor frame."""
        force = self.data.sensordata[self._force_adr] - self.bias[:3]
        if self.ticks == self.spike_tick:
            force = force + self.spike
        if self.config.force_noise > 0:
            force = force + self.rng.normal(0.0, self.config.force_noise, 3)
        return force

    def raw_wrench(self) -> np.ndarray:
        """Return the latest sample's raw force and torque, sensor frame, shape (6,)."""
        d = self.data
        return np.concatenate([d.sensordata[self._force_adr], d.sensordata[self._torque_adr]])

    def wrench(self) -> np.ndarray:
        """Return the latest sample's force on the tool and torque about the TCP, base frame."""
        d = self.data
        rot = d.site_xmat[self.ft_site].reshape(3, 3)
        # The sensor gives what the arm exerts on the probe; the surroundings
        # exert the opposite once the probe's weight is tared away.
        force = -(rot @ self.force())
        torque = -(rot @ (d.sensordata[self._torque_adr] - self.bias[3:]))
        lever = d.site_xpos[self.ft_site] - d.site_xpos[self._tcp_site]
        return np.concatenate([force, torque + np.cross(lever, force)])

    def spike_next(self, force_on_tool: np.ndarray) -> None:
        """Add ``force_on_tool`` (3,) [N], base frame, to the next sample only."""
        rot = self.data.site_xmat[self.ft_site].reshape(3, 3)
        self.spike = -(rot.T @ np.asarray(force_on_tool, dtype=float))
        self.spike_tick = self.ticks + 1

    def settled(self) -> bool:
        """Return True when every joint of the latest sample is at its set-point."""
        error = self.sample_q - self.true_offsets() - self.q_cmd
        return bool(np.max(np.abs(error)) < self.config.settle_tolerance)

    def hold_here(self) -> None:
        """Put the set-point where the arm is now, without a velocity lead."""
        self.q_cmd = self._q_prev = self.data.qpos[self.qadr] - self.true_offsets()

    def freeze_setpoint(self) -> None:
        """Keep the set-point where it is from now on (no velocity lead)."""
        self._q_prev = self.q_cmd

    def jump(self, duration: float) -> None:
        """Move the clock on by ``duration`` [s] with the arm settled on its set-point."""
        d = self.data
        d.time += duration
        d.qvel[:] = 0.0
        d.qpos[self.qadr] = self.q_cmd + self.true_offsets()
        mujoco.mj_forward(self.model, d)
        self._q_prev = self.q_cmd

    def tick(self) -> None:
        """Set the servo targets, step the physics one period, keep the sample's state."""
        m, d = self.model, self.data
        self.ticks += 1
        # kp (ctrl - q) - kv qdot with ctrl = q_cmd + kv / kp * qdot_cmd: PD without lag.
        velocity = (self.q_cmd - self._q_prev) / self.period
        self._q_prev = self.q_cmd
        d.ctrl[self._act] = self.q_cmd + self.true_offsets() + self._lead * velocity
        if self.steps > 1:
            mujoco.mj_step(m, d, self.steps - 1)
        self.sample_q = d.qpos[self.qadr].copy()
        self.sample_t = float(d.time)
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
            raise SimulationUnstable(float(d.time), problem)
