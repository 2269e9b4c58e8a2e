"""Motion profiles of the emulated controller: trapezoids and straight-line joint paths.

The controller plans with the nominal model at its own readings, as a real
controller does with its kinematics: a straight TCP line becomes a joint path
sampled every :data:`PATH_STEP` by damped least-squares IK (the sampler's),
interpolated linearly in between (the chord error over 1 mm is nanometres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibration.design.ik import solve_ik
from calibration.io.setup import CellSetup
from calibration.models.kinematics import tcp_pose_jacobian

PATH_STEP = 0.001  # [m]


@dataclass(frozen=True)
class Trapezoid:
    """A rest-to-rest move over ``distance`` with a speed and acceleration limit."""

    distance: float
    speed: float
    acceleration: float

    @property
    def duration(self) -> float:
        """Return the time the move takes [s]."""
        if self.distance <= 0:
            return 0.0
        if self.distance > self.speed**2 / self.acceleration:
            return self.distance / self.speed + self.speed / self.acceleration
        return 2.0 * math.sqrt(self.distance / self.acceleration)

    def covered(self, t: float) -> float:
        """Return the distance covered at time ``t`` [s] (clamped to the move)."""
        if self.distance <= 0:
            return 0.0
        a, duration = self.acceleration, self.duration
        peak = min(self.speed, math.sqrt(self.distance * a))
        ramp = peak / a
        if t <= 0:
            return 0.0
        if t < ramp:
            return 0.5 * a * t * t
        if t < duration - ramp:
            return 0.5 * a * ramp * ramp + peak * (t - ramp)
        if t < duration:
            return self.distance - 0.5 * a * (duration - t) ** 2
        return self.distance


@dataclass(frozen=True, eq=False)
class LinePath:
    """Joint commands along a straight TCP line, sampled at equal travel steps.

    Attributes
    ----------
    step : float
        Travel between samples [m].
    q : ndarray, shape (k, 6)
        Joint commands (readings) at travel ``0, step, 2 step, ...`` [rad].
    """

    step: float
    q: np.ndarray

    def at(self, travel: float) -> np.ndarray:
        """Return the joint command at ``travel`` [m], shape (6,)."""
        last = len(self.q) - 2
        i = min(max(int(travel / self.step), 0), last)
        frac = (travel - i * self.step) / self.step
        return self.q[i] + frac * (self.q[i + 1] - self.q[i])


def line_path(
    setup: CellSetup, q_start: np.ndarray, direction: np.ndarray, travel: float
) -> LinePath | None:
    """Return the joint path of the TCP moving ``travel`` [m] along unit ``direction`` (3,).

    ``q_start`` (6,) [rad] is treated as model angles (the controller's view).
    Returns None when the nominal IK cannot follow the line (a singularity
    or the workspace boundary).
    """
    count = max(1, math.ceil(travel / PATH_STEP))
    step = travel / count
    tcp, rot, _ = tcp_pose_jacobian(setup.robot, q_start[None], setup.probe.tcp_in_flange)
    s = step * np.arange(count + 1)
    targets = tcp[0] + s[:, None] * direction
    seeds = np.repeat(q_start[None], count + 1, 0)
    q, ok = solve_ik(setup, targets, np.repeat(rot, count + 1, 0), seeds, iterations=30)
    if not np.all(ok):
        return None
    q = q_start + (q - q_start + np.pi) % (2 * np.pi) - np.pi
    if np.max(np.abs(np.diff(q, axis=0))) > 0.05:
        return None  # a branch jump, not a smooth line
    return LinePath(step=step, q=q)
