"""The cell setup: robot model, probe and plates, loaded from TOML and checked once.

Format (ARCHITECTURE.md)::

    [robot]
    model = "ur5"                  # or: urdf = "arm.urdf"; tip_frame = "tool0"
    [probe]
    tcp = [0.03, 0.0, 0.10]        # hemisphere centre in the flange frame, m
    radius = 0.01                  # m
    [[planes]]
    name = "plate0"
    point = [0.0, -0.45, 0.10]     # on the plate surface, base frame, m
    normal = [0.0, -0.479, 0.878]  # outward (towards the probe); normalised on load
    size = [0.30, 0.30]            # optional usable extent, m
    estimate = false               # true: the plate pose is only a starting guess

The extent ``size = [su, sv]`` is centred on ``point`` along the plate's in-plane
axes: ``u`` is the base x axis projected onto the plate (the base y axis when
the normal is nearly along x), ``v = normal x u``.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from calibration.errors import ModelError, SetupError
from calibration.robots import RobotModel, dh_model, from_urdf

DEFAULT_PLATE_SIZE = (0.20, 0.20)


@dataclass(frozen=True, eq=False)
class Probe:
    """The calibration probe: a hemisphere whose centre is the TCP."""

    tcp_in_flange: np.ndarray  # (3,) [m]
    radius: float  # [m]


@dataclass(frozen=True, eq=False)
class Plate:
    """A flat calibration plate: a point on its surface and its outward unit normal."""

    name: str
    point: np.ndarray  # (3,) base frame [m]
    normal: np.ndarray  # (3,) unit, base frame
    size: tuple[float, float] = DEFAULT_PLATE_SIZE
    estimate: bool = False

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the in-plane unit axes ``(u, v)`` of the plate's extent, base frame."""
        ref = np.array([1.0, 0.0, 0.0])
        if abs(self.normal @ ref) > 0.9:
            ref = np.array([0.0, 1.0, 0.0])
        u = ref - (ref @ self.normal) * self.normal
        u /= np.linalg.norm(u)
        return u, np.cross(self.normal, u)

    def plane_height(self, radius: float) -> float:
        """Return ``h`` of the calibration plane ``normal . p = h`` (surface + radius) [m]."""
        return float(self.normal @ self.point) + radius


@dataclass(frozen=True, eq=False)
class CellSetup:
    """Everything about the cell the solver and the sampler need."""

    robot: RobotModel
    probe: Probe
    plates: tuple[Plate, ...]
    source: str = "<memory>"

    def plate_index(self, name: str) -> int:
        """Return the index of the plate called ``name``; ``KeyError`` if there is none."""
        for i, plate in enumerate(self.plates):
            if plate.name == name:
                return i
        raise KeyError(name)

    @property
    def plate_names(self) -> tuple[str, ...]:
        """Names of the plates in file order."""
        return tuple(p.name for p in self.plates)


def _line_of(text: str, pattern: str, occurrence: int = 0) -> int | None:
    hits = [i + 1 for i, line in enumerate(text.splitlines()) if re.search(pattern, line)]
    return hits[occurrence] if occurrence < len(hits) else None


class _Reader:
    """Validates one table of the TOML with errors that name the file and line."""

    def __init__(self, path: str, text: str) -> None:
        self.path = path
        self.text = text

    def fail(self, problem: str, pattern: str | None = None, occurrence: int = 0) -> SetupError:
        line = _line_of(self.text, pattern, occurrence) if pattern else None
        return SetupError(self.path, problem, line)

    def keys(self, table: dict[str, Any], allowed: set[str], where: str, occ: int = 0) -> None:
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise self.fail(
                f"unknown key {unknown[0]!r} in {where} (allowed: {', '.join(sorted(allowed))})",
                rf"^\s*{re.escape(unknown[0])}\s*=",
                occ,
            )

    def vector(self, table: dict[str, Any], key: str, size: int, where: str, occ: int = 0):
        value = table.get(key)
        pattern = rf"^\s*{re.escape(key)}\s*="
        if value is None:
            raise self.fail(f"{where} needs {key!r}", None)
        if not isinstance(value, list) or len(value) != size:
            raise self.fail(f"{where}.{key} must be a list of {size} numbers", pattern, occ)
        if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
            raise self.fail(f"{where}.{key} must hold numbers only", pattern, occ)
        array = np.array(value, dtype=float)
        if not np.all(np.isfinite(array)):
            raise self.fail(f"{where}.{key} holds a NaN or infinite value", pattern, occ)
        return array

    def number(self, table: dict[str, Any], key: str, where: str) -> float:
        value = table.get(key)
        pattern = rf"^\s*{re.escape(key)}\s*="
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise self.fail(f"{where}.{key} must be a number", pattern)
        if not math.isfinite(value):
            raise self.fail(f"{where}.{key} is NaN or infinite", pattern)
        return float(value)


def load_setup(path: str | Path) -> CellSetup:
    """Return the cell setup read from the TOML file ``path``, validated.

    Raises
    ------
    SetupError
        Naming the file, the line where it can be found, and the problem.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SetupError(path, f"cannot read: {exc.strerror}") from exc
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SetupError(path, f"not valid TOML: {exc}") from exc
    return parse_setup(doc, str(path), text, base_dir=path.parent)


def parse_setup(
    doc: dict[str, Any], source: str = "<memory>", text: str = "", base_dir: Path | None = None
) -> CellSetup:
    """Return the cell setup from an already parsed TOML document."""
    reader = _Reader(source, text)
    reader.keys(doc, {"robot", "probe", "planes"}, "the setup")
    for section in ("robot", "probe", "planes"):
        if section not in doc:
            raise reader.fail(f"missing [{section}] section")
    robot = _parse_robot(reader, doc["robot"], base_dir or Path("."))
    probe_doc = doc["probe"]
    reader.keys(probe_doc, {"tcp", "radius"}, "[probe]")
    tcp = reader.vector(probe_doc, "tcp", 3, "probe")
    radius = reader.number(probe_doc, "radius", "probe")
    if not 0.0 < radius < 0.1:
        raise reader.fail(f"probe.radius must be in (0, 0.1) m, got {radius}", r"^\s*radius\s*=")
    planes = doc["planes"]
    if not isinstance(planes, list) or not planes:
        raise reader.fail("[[planes]] must list at least one plate", r"planes")
    plates = tuple(_parse_plate(reader, p, i) for i, p in enumerate(planes))
    names = [p.name for p in plates]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise reader.fail(f"plate name {name!r} is used twice", rf"name\s*=\s*\"{name}\"", 1)
    return CellSetup(robot=robot, probe=Probe(tcp, radius), plates=plates, source=source)


def _parse_robot(reader: _Reader, table: dict[str, Any], base_dir: Path) -> RobotModel:
    reader.keys(table, {"model", "urdf", "tip_frame"}, "[robot]")
    if ("model" in table) == ("urdf" in table):
        raise reader.fail("[robot] needs exactly one of 'model' or 'urdf'", r"^\s*\[robot\]")
    try:
        if "model" in table:
            return dh_model(str(table["model"]))
        urdf = Path(str(table["urdf"]))
        if not urdf.is_absolute():
            urdf = base_dir / urdf
        return from_urdf(urdf, str(table.get("tip_frame", "tool0")))
    except ModelError as exc:
        key = "model" if "model" in table else "urdf"
        raise reader.fail(exc.problem, rf"^\s*{key}\s*=") from exc


def _parse_plate(reader: _Reader, table: Any, index: int) -> Plate:
    where = f"planes[{index}]"
    if not isinstance(table, dict):
        raise reader.fail(f"{where} must be a table")
    reader.keys(table, {"name", "point", "normal", "size", "estimate"}, where, index)
    name = table.get("name")
    if not isinstance(name, str) or not name.strip() or "," in name:
        raise reader.fail(f"{where}.name must be a non-empty string without commas", r"\[\[planes")
    point = reader.vector(table, "point", 3, where, index)
    normal = reader.vector(table, "normal", 3, where, index)
    length = float(np.linalg.norm(normal))
    if length < 1e-9:
        raise reader.fail(f"{where}.normal has zero length", r"^\s*normal\s*=", index)
    size = DEFAULT_PLATE_SIZE
    if "size" in table:
        extent = reader.vector(table, "size", 2, where)
        if np.any(extent <= 0):
            raise reader.fail(f"{where}.size must be positive", r"^\s*size\s*=")
        size = (float(extent[0]), float(extent[1]))
    estimate = table.get("estimate", False)
    if not isinstance(estimate, bool):
        raise reader.fail(f"{where}.estimate must be true or false", r"^\s*estimate\s*=")
    return Plate(name=name, point=point, normal=normal / length, size=size, estimate=estimate)
