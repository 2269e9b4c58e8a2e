"""The identification problem: residuals of contacts from their planes and the Jacobian.

Unknowns: the six joint offsets and, for every plate with ``estimate = true``,
three plane parameters. A plane is ``normal . p = height`` (the calibration
plane: plate surface moved out by the probe radius). Its normal is updated on
the sphere through two tangent angles along the plate's in-plane axes, its
height directly, so a plane has exactly three parameters and no gauge of its
own.

Residual of contact i on plane k: ``normal_k . tcp(q_read_i + offsets) - height_k`` [m].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.geometry import in_plane_axes
from calibration.models.kinematics import tcp_along_normals

N_OFFSETS = 6
PLANE_PARAMS = 3  # two tilt angles [rad] and the height [m]


@dataclass(frozen=True, eq=False)
class Planes:
    """Current plane estimates: ``normals`` (k, 3) unit, ``heights`` (k,) [m]."""

    normals: np.ndarray
    heights: np.ndarray

    @classmethod
    def from_setup(cls, setup: CellSetup) -> Planes:
        """Return the planes as the setup gives them (the starting guess)."""
        normals = np.array([p.normal for p in setup.plates])
        heights = np.array([p.plane_height(setup.probe.radius) for p in setup.plates])
        return cls(normals, heights)

    def tangent_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Return two unit tangent axes per plane, each of shape (k, 3)."""
        return in_plane_axes(self.normals)

    def moved(self, plane: int, tilt_u: float, tilt_v: float, dheight: float) -> Planes:
        """Return the planes with ``plane`` tilted by two tangent angles and shifted."""
        u, v = self.tangent_axes()
        normals = self.normals.copy()
        heights = self.heights.copy()
        moved = normals[plane] + np.tan(tilt_u) * u[plane] + np.tan(tilt_v) * v[plane]
        normals[plane] = moved / np.linalg.norm(moved)
        heights[plane] += dheight
        return Planes(normals, heights)


def estimated_plates(setup: CellSetup, plate_index: np.ndarray) -> tuple[int, ...]:
    """Return the indices of the plates whose pose is estimated from these contacts.

    A plate with ``estimate = true`` and no contact has nothing to be
    estimated from; its pose stays as the setup gives it (it is not used).

    Parameters
    ----------
    plate_index : ndarray, shape (n_contacts,), int
    """
    used = set(np.asarray(plate_index).tolist())
    return tuple(k for k, plate in enumerate(setup.plates) if plate.estimate and k in used)


def identified_columns(free: np.ndarray, n_params: int) -> np.ndarray:
    """Return the parameter columns that are estimated: free offsets, then every plane's.

    Parameters
    ----------
    free : ndarray, shape (6,), bool
        Identifiable offsets (the others are held at their prior).
    n_params : int
        Columns of the problem's Jacobian.
    """
    return np.concatenate([np.flatnonzero(free), np.arange(N_OFFSETS, n_params)])


@dataclass(frozen=True, eq=False)
class Problem:
    """A built identification problem: what is fixed and what is estimated."""

    setup: CellSetup
    samples: ContactSamples
    estimated_planes: tuple[int, ...]  # plate indices whose pose is estimated

    @classmethod
    def build(cls, setup: CellSetup, samples: ContactSamples) -> Problem:
        """Return the problem of ``samples`` on ``setup``: offsets + the estimated plates."""
        return cls(setup, samples, estimated_plates(setup, samples.plate_index))

    @classmethod
    def at_poses(cls, setup: CellSetup, plate_index: np.ndarray, q_model: np.ndarray) -> Problem:
        """Return the problem of contacts at joint configurations ``q_model`` (n_poses, 6).

        For predictions before any contact exists (design, advice): the
        configurations stand in for the readings.
        """
        samples = ContactSamples(
            plate_index=np.asarray(plate_index), q_read=np.asarray(q_model, dtype=float)
        )
        return cls.build(setup, samples)

    def nominal(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return :meth:`evaluate` at zero offsets and the planes as the setup gives them."""
        return self.evaluate(np.zeros(N_OFFSETS), Planes.from_setup(self.setup))

    @property
    def n_params(self) -> int:
        """Number of unknowns: 6 offsets + 3 per estimated plate."""
        return N_OFFSETS + PLANE_PARAMS * len(self.estimated_planes)

    def evaluate(
        self, offsets: np.ndarray, planes: Planes
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return residuals (n,) [m], the Jacobian (n, n_params) and the TCPs (n, 3) [m].

        Jacobian columns: the six offsets [m/rad], then per estimated plate its
        two tilt angles [m/rad] and its height [m/m].
        """
        idx = self.samples.plate_index
        normals = planes.normals[idx]
        q_model = self.samples.q_read + offsets
        tcp, rows = tcp_along_normals(
            self.setup.robot, q_model, self.setup.probe.tcp_in_flange, normals
        )
        residuals = np.einsum("ij,ij->i", normals, tcp) - planes.heights[idx]
        jac = np.zeros((len(idx), self.n_params))
        jac[:, :N_OFFSETS] = rows
        if self.estimated_planes:
            u, v = planes.tangent_axes()
            for slot, plane in enumerate(self.estimated_planes):
                on = idx == plane
                col = N_OFFSETS + PLANE_PARAMS * slot
                jac[on, col] = tcp[on] @ u[plane]
                jac[on, col + 1] = tcp[on] @ v[plane]
                jac[on, col + 2] = -1.0
        return residuals, jac, tcp

    def step(self, offsets: np.ndarray, planes: Planes, delta: np.ndarray):
        """Return ``(offsets, planes)`` moved by the parameter step ``delta`` (n_params,)."""
        new_offsets = offsets + delta[:N_OFFSETS]
        for slot, plane in enumerate(self.estimated_planes):
            col = N_OFFSETS + PLANE_PARAMS * slot
            planes = planes.moved(plane, delta[col], delta[col + 1], delta[col + 2])
        return new_offsets, planes
