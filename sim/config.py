"""The emulated cell's realism options from the setup's ``[sim]`` table.

The setup loader keeps ``[sim]`` raw (``CellSetup.sim_table``, with the line of
each key); this module checks it the way the rest of the setup is checked (an
unknown key, a wrong type or a value out of range is a ``SetupError`` naming
the file and the key's line) and turns it into an :class:`EmulatorConfig` and
a :class:`DriftConfig`. Without a ``[sim]`` table the cell is
:data:`DEFAULT`: an e-Series controller with realistic encoders and force
noise, stiff contacts, no compliance, no link or frame errors, every plate
where the setup says, no drift.

Everything here is the emulated cell's hidden truth: the identification reads
the setup's robot, probe, plates and distances, never ``[sim]``.

Keys of ``[sim]`` (all optional; units SI)::

    [sim]
    sensing_rate = 500.0           # Hz, (0, 1000]: 500 e-Series, 125 CB-series;
                                   # one sensor sample per tick of whole 1 ms steps
    encoder_noise = 1e-5           # rad, [0, 0.01]: std of each joint reading
    encoder_quantum = 5.992e-6     # rad, [0, 0.01]: reading resolution (2 pi / 2**20);
                                   # 0 = continuous
    force_noise = 0.05             # N, [0, 10]: std of each force component
    contact_time_constant = 0.002  # s, [0.002, 0.1]: MuJoCo solref time constant of
                                   # probe contacts; 0.002 ~ 8,600 N/mm (0.6 um at 5 N),
                                   # 0.02 ~ 90 N/mm (53 um at 5 N); stiffness ~ 1/t^2
    joint_compliance = false       # a torsion spring behind each encoder (sim.mjcf)
    joint_stiffness = [2e5, 2e5, 1e5, 2e4, 2e4, 2e4]  # N m/rad, each in [1e3, 1e7]:
                                   # the springs' stiffness; needs joint_compliance = true
    link_errors = [0, 0, 0, 0, 0, 0]  # m, each in [-0.005, 0.005]: unmodelled change
                                   # of each link's length (joint i to i+1, flange last)
    frame_errors = [[0, 0, 0, 0, 0, 0], ...]  # 7 rows [dx, dy, dz, rx, ry, rz]: the error
                                   # of each fixed placement (base to joint 1, joint i to
                                   # i+1, joint 6 to flange), m each in [-0.005, 0.005],
                                   # rad each in [-0.01, 0.01], in the placement's own
                                   # frame: T = T_nominal exp(row), after link_errors
                                   # (calibration.models.frames)

    [sim.plates.plate0]            # where a plate really is (a plate left out is where
                                   # the setup says); the key is the setup's plate name
    shift = 0.0                    # m, [-0.05, 0.05]: along the setup's normal
    tilt = [0.0, 0.0]              # rad, each in [-0.05, 0.05]: about the plate's
                                   # in-plane axes u and v (calibration.io.setup)

    [sim.drift]                    # the hidden offsets moving with emulated time
    thermal_plateau = [0, 0, 0, 0, 0, 0]  # rad, each in [-0.05, 0.05]: change when warm
    thermal_time_constant = 3600.0 # s, [1, 1e6]
    warmup_start = 0.0             # s, [0, 1e9]: emulated time the arm starts working
    walk_std = 0.0                 # rad/sqrt(s), [0, 1e-3]: random-walk intensity
    walk_interval = 60.0           # s, [1, 1e6]: grid of the random walk
    seed = 0                       # integer >= 0: the walk's generator
    knocks = [{time = 18000.0, delta = [0, 0, 0.005, 0, 0, 0]}]
                                   # sudden steps: emulated time [s, >= 0] and the
                                   # change of each offset [rad, each in [-0.1, 0.1]]

The hidden offsets at time 0 are not in the setup: they are the experiment's
(``--true-offsets``), given to :func:`drift_config`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from calibration.errors import SetupError
from calibration.io.setup import CellSetup, plate_name
from sim.arm import EmulatorConfig
from sim.drift import N_JOINTS, DriftConfig, Knock, constant
from sim.mjcf import COMPLIANCE_STIFFNESS, PlateError, SceneOptions

# An e-Series controller: 500 Hz, encoder noise ~1e-5 rad and 20-bit
# quantisation, 0.05 N force noise; stiff contact, rigid joints, exact links.
DEFAULT = EmulatorConfig(
    sensing_rate=500.0, encoder_noise=1e-5, encoder_quantum=2 * math.pi / 2**20, force_noise=0.05
)
MAX_RATE = 1.0 / DEFAULT.scene.timestep  # [Hz] one sample per physics step at most
# Stiffest contact MuJoCo advises: a time constant of twice the timestep.
MIN_CONTACT_TIME_CONSTANT = 2 * DEFAULT.scene.timestep


@dataclass(frozen=True)
class _Number:
    """A number key: its range [low, high] (``open_low``: low excluded)."""

    low: float
    high: float
    open_low: bool = False


@dataclass(frozen=True)
class _Vector:
    """``size`` numbers, each in [-bound, bound], or in [low, bound] when ``low`` is given."""

    bound: float
    size: int = N_JOINTS
    low: float | None = None


@dataclass(frozen=True)
class _Rows:
    """``rows`` lists of numbers, column j in [-bounds[j], bounds[j]]."""

    rows: int
    bounds: tuple[float, ...]
    what: str


_Kind = _Number | _Vector | _Rows | type[bool] | type[int]

# A frame error row: translations [m] then a rotation vector [rad]. The bounds
# are ten times a UR arm's factory corrections (0.03-0.5 mm, fractions of a mrad).
FRAME_ERROR_BOUNDS = (0.005, 0.005, 0.005, 0.01, 0.01, 0.01)

SIM_KEYS: dict[str, _Kind] = {
    "sensing_rate": _Number(0.0, MAX_RATE, open_low=True),
    "encoder_noise": _Number(0.0, 0.01),
    "encoder_quantum": _Number(0.0, 0.01),
    "force_noise": _Number(0.0, 10.0),
    "contact_time_constant": _Number(MIN_CONTACT_TIME_CONSTANT, 0.1),
    "joint_compliance": bool,
    "joint_stiffness": _Vector(1e7, low=1e3),
    "link_errors": _Vector(0.005),
    "frame_errors": _Rows(7, FRAME_ERROR_BOUNDS, "[dx, dy, dz, rx, ry, rz] (m, rad)"),
}
PLATE_KEYS: dict[str, _Kind] = {"shift": _Number(-0.05, 0.05), "tilt": _Vector(0.05, size=2)}
DRIFT_KEYS: dict[str, _Kind] = {
    "thermal_plateau": _Vector(0.05),
    "thermal_time_constant": _Number(1.0, 1e6),
    "warmup_start": _Number(0.0, 1e9),
    "walk_std": _Number(0.0, 1e-3),
    "walk_interval": _Number(1.0, 1e6),
    "seed": int,
}
KNOCK_KEYS: dict[str, _Kind] = {"time": _Number(0.0, 1e9), "delta": _Vector(0.1)}


class _Checker:
    """Checks keys of the raw [sim] table; errors name the file and the key's line."""

    def __init__(self, setup: CellSetup) -> None:
        self.source = setup.source
        self.lines = setup.sim_lines

    def fail(self, path: str, problem: str) -> SetupError:
        parent = path.rpartition(".")[0]
        line = self.lines.get(path) or self.lines.get(parent)
        return SetupError(self.source, problem, line)

    def table(
        self, table: Any, kinds: Mapping[str, _Kind], where: str, tables: tuple[str, ...] = ()
    ) -> dict[str, Any]:
        """Return the checked values of ``table`` (a dict) by key; sub-``tables`` are skipped."""
        prefix = "" if where == "sim" else where.removeprefix("sim.") + "."
        if not isinstance(table, Mapping):
            raise self.fail(prefix.rstrip("."), f"[{where}] must be a table")
        out = {}
        for key, value in table.items():
            path = prefix + key
            if key in tables:
                continue
            if key not in kinds:
                allowed = ", ".join(sorted([*kinds, *tables]))
                raise self.fail(path, f"unknown key {key!r} in [{where}] (allowed: {allowed})")
            out[key] = self.value(path, f"{where}.{key}", value, kinds[key])
        return out

    def value(self, path: str, name: str, value: Any, kind: _Kind) -> Any:
        if kind is bool:
            if not isinstance(value, bool):
                raise self.fail(path, f"{name} must be true or false")
            return value
        if kind is int:
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise self.fail(path, f"{name} must be a non-negative integer")
            return value
        if isinstance(kind, _Vector):
            if not isinstance(value, list) or len(value) != kind.size:
                raise self.fail(path, f"{name} must be a list of {kind.size} numbers")
            low = -kind.bound if kind.low is None else kind.low
            return tuple(
                self.number(path, f"{name}[{i}]", v, _Number(low, kind.bound))
                for i, v in enumerate(value)
            )
        if isinstance(kind, _Rows):
            width = len(kind.bounds)
            if not (
                isinstance(value, list)
                and len(value) == kind.rows
                and all(isinstance(row, list) and len(row) == width for row in value)
            ):
                shape = f"{kind.rows} rows of {width} numbers {kind.what}"
                raise self.fail(path, f"{name} must be a list of {shape}")
            return tuple(
                tuple(
                    self.number(path, f"{name}[{i}][{j}]", v, _Number(-bound, bound))
                    for j, (v, bound) in enumerate(zip(row, kind.bounds, strict=True))
                )
                for i, row in enumerate(value)
            )
        assert isinstance(kind, _Number)  # the tables above hold nothing else
        return self.number(path, name, value, kind)

    def number(self, path: str, name: str, value: Any, kind: _Number) -> float:
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise self.fail(path, f"{name} must be a number")
        number = float(value)
        low_ok = number > kind.low if kind.open_low else number >= kind.low
        if not (math.isfinite(number) and low_ok and number <= kind.high):
            bracket = "(" if kind.open_low else "["
            raise self.fail(
                path, f"{name} must be in {bracket}{kind.low:g}, {kind.high:g}], got {value}"
            )
        return number


def _sim_values(setup: CellSetup) -> dict[str, Any]:
    """Return the checked top-level [sim] values (without the drift and plates sub-tables)."""
    return _Checker(setup).table(setup.sim_table, SIM_KEYS, "sim", tables=("drift", "plates"))


def emulator_config(setup: CellSetup) -> EmulatorConfig:
    """Return the emulated cell's options from the setup's ``[sim]`` table.

    Keys left out take the values of :data:`DEFAULT` (all of them when the
    setup has no ``[sim]``).

    Raises
    ------
    SetupError
        An unknown key, a wrong type, or a value out of range, naming the
        setup file and the key's line; ``joint_stiffness`` without
        ``joint_compliance = true``; a ``[sim.plates]`` entry for a plate the
        setup does not have.
    """
    checker = _Checker(setup)
    values = _sim_values(setup)
    compliance = values.get("joint_compliance", DEFAULT.scene.compliance)
    if "joint_stiffness" in values and not compliance:
        raise checker.fail(
            "joint_stiffness", "sim.joint_stiffness needs joint_compliance = true (no springs)"
        )
    scene = SceneOptions(
        contact_solref=(
            values.get("contact_time_constant", DEFAULT.scene.contact_solref[0]),
            DEFAULT.scene.contact_solref[1],
        ),
        compliance=compliance,
        joint_stiffness=values.get("joint_stiffness", COMPLIANCE_STIFFNESS),
        link_errors=values.get("link_errors", DEFAULT.scene.link_errors),
        frame_errors=values.get("frame_errors", DEFAULT.scene.frame_errors),
        plate_errors=_plate_errors(checker, setup),
    )
    direct = {
        key: values[key]
        for key in ("sensing_rate", "encoder_noise", "encoder_quantum", "force_noise")
        if key in values
    }
    return replace(DEFAULT, scene=scene, **direct)


def _plate_errors(checker: _Checker, setup: CellSetup) -> tuple[PlateError, ...]:
    """Return the checked ``[sim.plates.<name>]`` tables, in the setup's plate order."""
    tables = setup.sim_table.get("plates", {})
    if not isinstance(tables, Mapping):
        raise checker.fail("plates", "[sim.plates] must be a table of [sim.plates.<plate name>]")
    by_name = {}
    for key, table in tables.items():
        name = plate_name(key)
        if name not in setup.plate_indices:
            raise checker.fail(
                f"plates.{key}",
                f"unknown plate {key!r} in [sim.plates] (the setup's plates: "
                f"{', '.join(setup.plate_names)})",
            )
        if name in by_name:
            raise checker.fail(f"plates.{key}", f"plate {name!r} is given twice in [sim.plates]")
        values = checker.table(table, PLATE_KEYS, f"sim.plates.{key}")
        by_name[name] = PlateError(
            name=name, shift=values.get("shift", 0.0), tilt=values.get("tilt", (0.0, 0.0))
        )
    return tuple(by_name[p] for p in setup.plate_names if p in by_name)


def drift_config(setup: CellSetup, true_offsets: np.ndarray) -> DriftConfig:
    """Return how the hidden offsets evolve, from the setup's ``[sim.drift]``.

    ``true_offsets`` (6,) [rad] are the offsets at time 0; without
    ``[sim.drift]`` they stay constant.

    Raises
    ------
    SetupError
        As :func:`emulator_config`, for the keys of ``[sim.drift]``.
    """
    start = constant(true_offsets)
    if "drift" not in setup.sim_table:
        return start
    checker = _Checker(setup)
    table = setup.sim_table["drift"]
    values = checker.table(table, DRIFT_KEYS, "sim.drift", tables=("knocks",))
    if isinstance(table, Mapping) and "knocks" in table:
        values["knocks"] = _knocks(checker, table["knocks"])
    return replace(start, **values)


def _knocks(checker: _Checker, items: Any) -> tuple[Knock, ...]:
    """Return the checked ``[sim.drift] knocks`` (a list of {time, delta} tables), by time."""
    if not isinstance(items, list):
        raise checker.fail("drift.knocks", "sim.drift.knocks must be a list of {time, delta}")
    knocks = []
    for k, item in enumerate(items):
        where = f"sim.drift.knocks[{k}]"
        values = checker.table(item, KNOCK_KEYS, where)
        missing = sorted(set(KNOCK_KEYS) - set(values))
        if missing:
            raise checker.fail("drift.knocks", f"{where} needs {' and '.join(missing)}")
        knocks.append(Knock(values["time"], values["delta"]))
    return tuple(sorted(knocks, key=lambda knock: knock.time))
