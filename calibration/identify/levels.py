"""Model levels: which of the arm's kinematic parameters a solve estimates, and their prior.

The full parameter vector ``theta`` (48,) holds the six joint offsets [rad]
and the errors of the seven fixed placements (``calibration.models.frames``),
row-major ``[dx, dy, dz, rx, ry, rz]`` per placement [m, rad]. A level is a
linear map ``theta = basis @ phi`` from its own parameters ``phi``:

``offsets``
    the six joint offsets (Lind 2012);
``lengths``
    the offsets and the length of every link with a nominal length, along its
    nominal direction (what ``[sim] link_errors`` changes; a UR arm has six:
    d1, a2, a3, d4, d5, d6);
``geometric``
    the whole model: the offsets and every placement error except the two
    directions of each joint that another parameter already is: a turn of a
    placement about the next joint's axis is that joint's offset (dropped),
    and a shift along that axis commutes with the turn, so it equals a shift
    of the next placement (kept in both: the prior splits it, no contact can).

Each parameter has a prior standard deviation by class (:class:`Prior`): the
solve is maximum a posteriori, so what the contacts cannot see is held at the
nominal model by a stated prior, never dropped silently. The defaults are the
size of the corrections a UR arm's factory calibration makes (lengths by
0.03-0.5 mm, axes by fractions of a milliradian), as the anchors of the
field quote them (KUKA's absolute-accuracy option: 0.1-0.3 mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.errors import InputError
from calibration.io.setup import CellSetup
from calibration.models.frames import N_PLACEMENTS, TWIST, placements
from calibration.models.robots import N_JOINTS, RobotModel

LEVELS = ("offsets", "lengths", "geometric")
N_THETA = N_JOINTS + N_PLACEMENTS * TWIST  # 6 offsets + 7 placements x 6
MIN_LENGTH_M = 1e-6  # a placement shorter than this has no length to correct
PLACEMENT_NAMES = ("base", "link 1", "link 2", "link 3", "link 4", "link 5", "flange")
COMPONENTS = ("dx", "dy", "dz", "rx", "ry", "rz")


@dataclass(frozen=True, kw_only=True)
class Prior:
    """Prior standard deviation per parameter class, about the nominal model (or the start).

    ``offset_rad``: a joint offset (weak: a mastering error can be 0.01 rad);
    ``translation_m``, ``rotation_rad``: a placement error's components.
    """

    offset_rad: float = 0.05
    translation_m: float = 2.5e-4
    rotation_rad: float = 5e-4

    def __post_init__(self) -> None:
        for name in ("offset_rad", "translation_m", "rotation_rad"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise InputError(f"prior {name}", f"must be a positive number, got {value!r}")

    @classmethod
    def of_setup(cls, setup: CellSetup) -> Prior:
        """Return the prior the setup states (``[prior]``), the defaults where it is silent."""
        stated = setup.prior
        if stated is None:
            return cls()
        given = {k: v for k, v in vars(stated).items() if v is not None}
        return cls(**given)

    def theta_std(self) -> np.ndarray:
        """Return the prior std of each of the 48 entries of ``theta``."""
        per_twist = [self.translation_m] * 3 + [self.rotation_rad] * 3
        return np.concatenate([np.full(N_JOINTS, self.offset_rad), np.tile(per_twist, 7)])


@dataclass(frozen=True, eq=False, kw_only=True)
class Level:
    """A level's parameters: ``basis`` (48, m) maps them into ``theta``; names and prior std."""

    name: str
    basis: np.ndarray
    names: tuple[str, ...]
    prior_std: np.ndarray  # (m,)

    @property
    def size(self) -> int:
        """Return the number of the level's parameters."""
        return self.basis.shape[1]

    def is_offsets(self) -> np.ndarray:
        """Return a bool per parameter: a joint offset."""
        return np.abs(self.basis[:N_JOINTS]).sum(axis=0) > 0


def level(robot: RobotModel, name: str, prior: Prior | None = None) -> Level:
    """Return the level ``name`` (one of :data:`LEVELS`) of ``robot``'s model."""
    if name not in LEVELS:
        raise InputError("model level", f"{name!r} is not one of {', '.join(LEVELS)}")
    prior = prior or Prior()
    theta_std = prior.theta_std()
    columns: list[np.ndarray] = []
    names: list[str] = []
    for j in range(N_JOINTS):
        columns.append(_unit(j))
        names.append(f"joint {j + 1} offset")
    if name == "lengths":
        for k, placement in enumerate(placements(robot)):
            length = float(np.linalg.norm(placement[:3, 3]))
            if length < MIN_LENGTH_M:
                continue
            # Along the nominal translation, expressed in the placement's own frame.
            direction = placement[:3, :3].T @ placement[:3, 3] / length
            column = np.zeros(N_THETA)
            column[_slot(k, 0) : _slot(k, 3)] = direction
            columns.append(column)
            names.append(f"{PLACEMENT_NAMES[k]} length")
    elif name == "geometric":
        axes = robot.joint_axes / np.linalg.norm(robot.joint_axes, axis=1)[:, None]
        for k in range(N_PLACEMENTS):
            for c in range(3):
                columns.append(_unit(_slot(k, c)))
                names.append(f"{PLACEMENT_NAMES[k]} {COMPONENTS[c]}")
            rotations = np.eye(3) if k == N_JOINTS else _normal_plane(axes[k])
            for r, direction in enumerate(rotations):
                column = np.zeros(N_THETA)
                column[_slot(k, 3) : _slot(k, 6)] = direction
                columns.append(column)
                label = COMPONENTS[3 + r] if k == N_JOINTS else f"tilt {'ab'[r]}"
                names.append(f"{PLACEMENT_NAMES[k]} {label}")
    basis = np.stack(columns, axis=1)
    # The prior of a column: that of the entries it moves (one class per column).
    prior_std = np.array([theta_std[np.flatnonzero(col)[0]] for col in basis.T])
    return Level(name=name, basis=basis, names=tuple(names), prior_std=prior_std)


def design_level(robot: RobotModel, model: str, prior: Prior | None = None) -> Level | None:
    """Return the level a pose design serves for a solve asked for ``model`` (None: offsets).

    ``"auto"`` may end at any level, so its poses serve the largest, the
    geometric model; ``"offsets"`` keeps the offsets' own design.
    """
    if model == "offsets":
        return None
    return level(robot, "geometric" if model == "auto" else model, prior)


def _slot(placement: int, component: int) -> int:
    return N_JOINTS + TWIST * placement + component


def _unit(i: int) -> np.ndarray:
    column = np.zeros(N_THETA)
    column[i] = 1.0
    return column


def _normal_plane(axis: np.ndarray) -> np.ndarray:
    """Return two unit rows spanning the plane normal to ``axis``, shape (2, 3)."""
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    a = np.cross(axis, helper)
    a /= np.linalg.norm(a)
    return np.stack([a, np.cross(axis, a)])


def split_theta(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return ``theta`` (48,) as its offsets (6,) [rad] and frame errors (7, 6) [m, rad]."""
    return theta[:N_JOINTS].copy(), theta[N_JOINTS:].reshape(N_PLACEMENTS, TWIST).copy()
