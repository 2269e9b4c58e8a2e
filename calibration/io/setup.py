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
    [[distances]]                  # optional, any number: a known length
    plates = ["gauge_low", "gauge_high"]  # two plates of this setup, parallel
    distance = 0.15                # m, (0, 5]: the second's surface above the first's
    std = 2e-6                     # m, > 0: how well that distance is known
    [prior]                        # optional: prior std per class, for levels past offsets
    translation_m = 2.5e-4         # m, (0, 0.01]: each component of a placement's error
    rotation_rad = 5e-4            # rad, (0, 0.1]; offset_rad (0, 0.1] a joint offset's
    [noise]                        # optional: the contacts' noise (std), for the solve
    q_std = 1e-5                   # rad, [0, 0.01]: each joint reading
    p_std = 1e-5                   # m, [0, 0.01]: a contact along the plate normal
    [sim]                          # optional: the emulated cell's realism (sim.config)

The extent ``size = [su, sv]`` is centred on ``point`` along the plate's in-plane
axes: ``u`` is the base x axis projected onto the plate (the base y axis when
the normal is nearly along x), ``v = normal x u``.

A known distance is a length artefact the probe touches: the two faces of a
step gauge or a gauge block standing on a plate, two plates fixed at a
calibrated separation. Their normals must agree to :data:`PARALLEL` rad and
point the same way; ``distance`` is how far the second plate's surface lies
above the first's along that common normal, so the setup's own points must
put the second above the first by about as much (:data:`DISTANCE_AGREEMENT`:
a guess of the pose, not the other plate or the wrong order). Plates and
probe fix where things are; only a known length fixes the scale of the arm
(ARCHITECTURE.md): two plates that are both ``estimate = true`` and a
distance between them are how a gauge whose pose in the base frame is not
known to micrometres gives that length. A gauge of 100-300 mm known to 1-2 um
resolves 1e-5 of scale; a plate's thickness (about 10 mm) only 1e-3.
"""

from __future__ import annotations

import math
import re
import tomllib
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from calibration.errors import ModelError, SetupError
from calibration.models.geometry import in_plane_axes
from calibration.models.robots import RobotModel, dh_model, from_urdf

DEFAULT_PLATE_SIZE = (0.20, 0.20)

# Plausible magnitudes, so that a unit slip (millimetres for metres) or a typo
# in an exponent is refused where it was written instead of ending in a fit
# that cannot converge. The largest industrial arms reach about 4 m.
MAX_DISTANCE = 10.0  # [m] a plate point or a plate extent
MAX_TCP = 2.0  # [m] probe centre from the flange centre; long tools are ~0.5 m
PROBE_RADIUS = (1e-4, 0.1)  # [m] the smallest styli have a 0.3 mm ball
# A normal is a direction, normalised on load: written as a unit vector or as
# small integers. A length outside this range is not a direction someone meant.
NORMAL_LENGTH = (1e-2, 1e2)
MAX_KNOWN_DISTANCE = 5.0  # [m] a known length: the largest arms reach about 4 m
PARALLEL = 1e-3  # [rad] the normals of two plates at a known distance agree this well
# [m] the setup's plate points must put the second plate this near the known
# distance above the first: the pose of an estimated plate is a guess, not its order.
DISTANCE_AGREEMENT = 0.01


def plate_name(text: str) -> str:
    """Return the canonical form of a plate name as written in a setup or a samples file.

    Surrounding white space is dropped and the text is Unicode NFC, so that
    ``" plate0"`` in the setup and ``plate0`` in a spreadsheet's CSV (or an
    ``é`` typed as one or two code points) name the same plate. The setup and
    the samples loaders both apply it; nothing else decides what a name is.
    """
    return unicodedata.normalize("NFC", text.strip())


def _plate_name_problem(name: str) -> str | None:
    """Return what makes a canonical plate name unusable, or None."""
    if not name:
        return "must not be empty"
    if "," in name:
        return "must not contain a comma (it is a CSV field)"
    if any(unicodedata.category(c)[0] == "C" for c in name):
        return "must not contain control characters (tabs, line breaks)"
    return None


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
        u, v = in_plane_axes(self.normal[None])
        return u[0], v[0]

    def plane_height(self, radius: float) -> float:
        """Return ``h`` of the calibration plane ``normal . p = h`` (surface + radius) [m]."""
        return float(self.normal @ self.point) + radius


@dataclass(frozen=True, kw_only=True)
class KnownDistance:
    """A known length: the second plate's surface lies ``distance`` above the first's.

    Attributes
    ----------
    first, second : int
        Indices of two parallel plates in ``CellSetup.plates``.
    distance : float
        Separation of the two surfaces along their common normal [m], > 0:
        the second is that far above the first, on the side its normal
        points to.
    std : float
        Standard deviation of ``distance`` [m], > 0.
    """

    first: int
    second: int
    distance: float
    std: float


@dataclass(frozen=True)
class ContactNoise:
    """The contacts' noise as the setup declares it (``[noise]``): standard deviations.

    ``q_std`` [rad] of each joint reading, ``p_std`` [m] of a contact along the
    plate normal; 0 means that noise is absent, not both.
    """

    q_std: float
    p_std: float


@dataclass(frozen=True)
class ModelPrior:
    """The prior std per parameter class the setup states (``[prior]``), for levels past offsets.

    ``offset_rad`` of a joint offset, ``translation_m`` and ``rotation_rad``
    of each component of a fixed placement's error; None: the default.
    """

    offset_rad: float | None = None
    translation_m: float | None = None
    rotation_rad: float | None = None


@dataclass(frozen=True, eq=False)
class CellSetup:
    """Everything about the cell the solver and the sampler need."""

    robot: RobotModel
    probe: Probe
    plates: tuple[Plate, ...]
    distances: tuple[KnownDistance, ...] = ()
    # The noise the cell's contacts have, when the setup says (the solve's
    # weights and its chi-square test); None: the caller's default.
    noise: ContactNoise | None = None
    # The prior std per parameter class when the setup states it (how far this
    # arm may be from its nominal table); None: the identification's defaults.
    prior: ModelPrior | None = None
    source: str = "<memory>"
    # The optional [sim] table, raw: the emulator's options, read and checked by
    # sim.config (calibration knows nothing of them), with the line of each key
    # ("key", or "sub.key" in a sub-table such as [sim.drift]) for its errors.
    sim_table: Mapping[str, Any] = field(default_factory=dict)
    sim_lines: Mapping[str, int | None] = field(default_factory=dict)

    def plate_index(self, name: str) -> int:
        """Return the index of the plate called ``name``; ``KeyError`` if there is none."""
        return self.plate_indices[plate_name(name)]

    @property
    def plate_indices(self) -> Mapping[str, int]:
        """The index of each plate by its name (a read-only view)."""
        return MappingProxyType(self._index_by_name)

    @cached_property
    def _index_by_name(self) -> dict[str, int]:
        # Built once (a dict: linear, and a setup stays picklable after a lookup).
        return {p.name: i for i, p in enumerate(self.plates)}

    @property
    def plate_names(self) -> tuple[str, ...]:
        """Names of the plates in file order."""
        return tuple(p.name for p in self.plates)


_HEADER = re.compile(r"^\s*\[(\[)?\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]")


class _Reader:
    """Validates the parsed TOML with errors that name the file and line.

    ``table`` names where a key lives: ``""`` for the top level, ``"robot"``,
    ``"probe"``, or ``("planes", i)`` for the i-th plate; a key is looked up
    only inside that table's lines.
    """

    def __init__(self, path: str, text: str) -> None:
        self.path = path
        self.lines = text.splitlines()
        self.ranges: dict[object, tuple[int, int]] = {}
        headers: list[tuple[int, object]] = []
        counts: dict[str, int] = {}
        for number, line in enumerate(self.lines, start=1):
            match = _HEADER.match(line)
            if match:
                name = match.group(2).strip()
                if match.group(1):  # an array of tables: [[planes]]
                    index = counts.get(name, 0)
                    counts[name] = index + 1
                    headers.append((number, (name, index)))
                else:
                    headers.append((number, name))
        first = headers[0][0] if headers else len(self.lines) + 1
        self.ranges[""] = (1, first)
        for i, (number, key) in enumerate(headers):
            stop = headers[i + 1][0] if i + 1 < len(headers) else len(self.lines) + 1
            self.ranges[key] = (number, stop)

    def line(self, table: object, key: str | None = None) -> int | None:
        """Return the line of ``key`` in ``table`` (of the table header without a key)."""
        if table not in self.ranges:
            # A section given as a plain value (robot = 5): find its assignment.
            name = table[0] if isinstance(table, tuple) else str(table)
            key, table = name, ""
        start, stop = self.ranges[table]
        if key is None:
            return start if table != "" else None
        pattern = re.compile(rf"^\s*[\"']?{re.escape(key)}[\"']?\s*=")
        for number in range(start, stop):
            if pattern.match(self.lines[number - 1]):
                return number
        header = re.compile(rf"^\s*\[+\s*{re.escape(key)}\s*\]")
        for number, text in enumerate(self.lines, start=1):
            if table == "" and header.match(text):
                return number
        return start if table != "" else None

    def header_line(self, dotted: str) -> int | None:
        """Return the line of the table header ``[dotted]`` (quotes and spacing aside), or None."""
        for name, (start, _) in self.ranges.items():
            if isinstance(name, str) and _dotted(name) == dotted:
                return start
        return None

    def fail(self, problem: str, table: object = "", key: str | None = None) -> SetupError:
        return SetupError(self.path, problem, self.line(table, key))

    def table(self, value: Any, table: object, where: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.fail(f"{where} must be a table, got {type(value).__name__}", table)
        return value

    def keys(self, table: dict[str, Any], allowed: set[str], where: str, at: object) -> None:
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise self.fail(
                f"unknown key {unknown[0]!r} in {where} (allowed: {', '.join(sorted(allowed))})",
                at,
                unknown[0],
            )

    def vector(self, table: dict[str, Any], key: str, size: int, where: str, at: object):
        value = table.get(key)
        if value is None:
            raise self.fail(f"{where} needs {key!r}", at)
        if not isinstance(value, list) or len(value) != size:
            raise self.fail(f"{where}.{key} must be a list of {size} numbers", at, key)
        if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
            raise self.fail(f"{where}.{key} must hold numbers only", at, key)
        if not all(math.isfinite(x) for x in value):
            raise self.fail(f"{where}.{key} holds a NaN or infinite value", at, key)
        return np.array(value, dtype=float)

    def number(self, table: dict[str, Any], key: str, where: str, at: object) -> float:
        value = table.get(key)
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise self.fail(f"{where}.{key} must be a number", at, key)
        if not math.isfinite(value):
            raise self.fail(f"{where}.{key} is NaN or infinite", at, key)
        return float(value)


def _dotted(header: str) -> str:
    """Return a table header's name with its parts unquoted: ``sim . "a b"`` -> ``sim.a b``."""
    return ".".join(part.strip().strip("\"'") for part in header.split("."))


def load_setup(path: str | Path) -> CellSetup:
    """Return the cell setup read from the TOML file ``path``, validated.

    Raises
    ------
    SetupError
        Naming the file, the line where it can be found, and the problem.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SetupError(path, f"cannot read: {exc.strerror}") from exc
    try:
        text = data.decode("utf-8-sig")  # an editor's byte order mark is dropped
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise SetupError(
            path, f"not UTF-8 text: byte 0x{data[exc.start]:02x} at offset {exc.start}", line
        ) from exc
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
    reader.keys(
        doc, {"robot", "probe", "planes", "distances", "noise", "prior", "sim"}, "the setup", ""
    )
    for section in ("robot", "probe", "planes"):
        if section not in doc:
            raise reader.fail(f"missing [{section}] section")
    robot = _parse_robot(reader, reader.table(doc["robot"], "robot", "[robot]"), base_dir)
    probe = _parse_probe(reader, reader.table(doc["probe"], "probe", "[probe]"))
    planes = doc["planes"]
    if not isinstance(planes, list) or not planes:
        raise reader.fail("[[planes]] must list at least one plate", ("planes", 0))
    plates = tuple(_parse_plate(reader, p, i) for i, p in enumerate(planes))
    seen: set[str] = set()  # a set: linear in the number of plates
    for i, plate in enumerate(plates):
        if plate.name in seen:
            raise reader.fail(f"plate name {plate.name!r} is used twice", ("planes", i), "name")
        seen.add(plate.name)
    distances = _parse_distances(reader, doc.get("distances", []), plates)
    noise = None
    if "noise" in doc:
        noise = _parse_noise(reader, reader.table(doc["noise"], "noise", "[noise]"))
    prior = None
    if "prior" in doc:
        prior = _parse_prior(reader, reader.table(doc["prior"], "prior", "[prior]"))
    sim_table, sim_lines = _raw_sim(reader, doc.get("sim", {}))
    return CellSetup(
        robot=robot,
        probe=probe,
        plates=plates,
        distances=distances,
        noise=noise,
        prior=prior,
        source=source,
        sim_table=sim_table,
        sim_lines=sim_lines,
    )


def _parse_distances(
    reader: _Reader, items: Any, plates: tuple[Plate, ...]
) -> tuple[KnownDistance, ...]:
    """Return the checked ``[[distances]]``, in file order."""
    if not isinstance(items, list):
        raise reader.fail("[[distances]] must be an array of tables", "", "distances")
    distances = [_parse_distance(reader, item, i, plates) for i, item in enumerate(items)]
    seen: set[frozenset[int]] = set()
    for i, known in enumerate(distances):
        pair = frozenset((known.first, known.second))
        if pair in seen:
            names = " and ".join(repr(plates[k].name) for k in (known.first, known.second))
            raise reader.fail(
                f"distances[{i}]: the distance between {names} is given twice",
                ("distances", i),
                "plates",
            )
        seen.add(pair)
    return tuple(distances)


def _parse_distance(
    reader: _Reader, table: Any, index: int, plates: tuple[Plate, ...]
) -> KnownDistance:
    where = f"distances[{index}]"
    at = ("distances", index)
    table = reader.table(table, at, where)
    reader.keys(table, {"plates", "distance", "std"}, where, at)
    for key in ("plates", "distance", "std"):
        if key not in table:
            raise reader.fail(f"{where} needs {key!r}", at)
    names = table["plates"]
    if not (isinstance(names, list) and len(names) == 2 and all(isinstance(n, str) for n in names)):
        raise reader.fail(f"{where}.plates must be a list of two plate names", at, "plates")
    indices = {p.name: i for i, p in enumerate(plates)}
    first, second = (plate_name(n) for n in names)
    for name in (first, second):
        if name not in indices:
            raise reader.fail(
                f"{where}.plates names {name!r}, not a plate of this setup "
                f"(plates: {', '.join(indices)})",
                at,
                "plates",
            )
    if first == second:
        raise reader.fail(f"{where}.plates names {first!r} twice: give two plates", at, "plates")
    low, high = plates[indices[first]], plates[indices[second]]
    angle = float(np.arccos(np.clip(low.normal @ high.normal, -1.0, 1.0)))
    if angle > PARALLEL:
        raise reader.fail(
            f"{where}: plates {first!r} and {second!r} are not parallel, their normals are "
            f"{angle:.3g} rad apart (at most {PARALLEL:g}; both must point the same way)",
            at,
            "plates",
        )
    distance = reader.number(table, "distance", where, at)
    if not 0 < distance <= MAX_KNOWN_DISTANCE:
        raise reader.fail(
            f"{where}.distance must be in (0, {MAX_KNOWN_DISTANCE:g}] m, got {distance:g} "
            "(metres; the second plate is the upper one)",
            at,
            "distance",
        )
    std = reader.number(table, "std", where, at)
    if std <= 0:
        raise reader.fail(f"{where}.std must be positive [m], got {std:g}", at, "std")
    normal = low.normal + high.normal
    said = float(normal @ (high.point - low.point) / np.linalg.norm(normal))
    if abs(said - distance) > DISTANCE_AGREEMENT:
        raise reader.fail(
            f"{where}: the setup puts {second!r} {said:.4f} m above {first!r} along their "
            f"normal, but distance says {distance:g} m (they must agree to "
            f"{DISTANCE_AGREEMENT * 1e3:g} mm: the second plate is the upper one)",
            at,
            "distance",
        )
    return KnownDistance(first=indices[first], second=indices[second], distance=distance, std=std)


def _raw_sim(reader: _Reader, value: Any) -> tuple[Mapping[str, Any], Mapping[str, int | None]]:
    """Return the [sim] table unchecked (sim.config checks it) and the line of each key.

    Keys of sub-tables at any depth are named by their dotted path below
    [sim] (``"drift.seed"``, ``"plates.plate0.shift"``); a sub-table's own
    line is its header's when it has one.
    """
    table = reader.table(value, "sim", "[sim]")
    lines: dict[str, int | None] = {}
    _key_lines(reader, "sim", table, "", lines)
    return dict(table), lines  # plain dicts: a setup stays picklable and copyable


def _key_lines(
    reader: _Reader, where: str, table: dict[str, Any], prefix: str, lines: dict[str, int | None]
) -> None:
    """Add the line of every key of ``table`` (the TOML table ``where``) to ``lines``."""
    for key, item in table.items():
        inner = f"{where}.{key}"
        header = reader.header_line(inner) if isinstance(item, dict) else None
        lines[prefix + key] = header if header is not None else reader.line(where, key)
        if isinstance(item, dict):
            _key_lines(reader, inner, item, f"{prefix}{key}.", lines)


# The largest declared noise: 0.01 rad (0.6 deg) of a reading, 10 mm of a
# contact; beyond it a unit slip (mm for m) is likelier than such a cell.
MAX_NOISE = 0.01


def _parse_noise(reader: _Reader, table: dict[str, Any]) -> ContactNoise:
    reader.keys(table, {"q_std", "p_std"}, "[noise]", "noise")
    values = {}
    for key, unit in (("q_std", "rad"), ("p_std", "m")):
        if key not in table:
            raise reader.fail(f"noise.{key} is missing [{unit}] (0 if absent)", "noise")
        value = reader.number(table, key, "noise", "noise")
        if not 0.0 <= value <= MAX_NOISE:
            raise reader.fail(
                f"noise.{key} must be in [0, {MAX_NOISE}] {unit}, got {value}", "noise", key
            )
        values[key] = value
    if values["q_std"] == 0 and values["p_std"] == 0:
        raise reader.fail("[noise] needs q_std or p_std above 0", "noise")
    return ContactNoise(q_std=values["q_std"], p_std=values["p_std"])


# The widest prior a class may state: 0.1 rad of an offset, 10 mm of a
# placement, 0.1 rad of its tilt; past that the linearisation of the solve
# is no longer small, and a unit slip (mm for m) is likelier.
PRIOR_BOUNDS = {"offset_rad": 0.1, "translation_m": 0.01, "rotation_rad": 0.1}


def _parse_prior(reader: _Reader, table: dict[str, Any]) -> ModelPrior:
    reader.keys(table, set(PRIOR_BOUNDS), "[prior]", "prior")
    values = {}
    for key, high in PRIOR_BOUNDS.items():
        if key in table:
            value = reader.number(table, key, "prior", "prior")
            if not 0.0 < value <= high:
                raise reader.fail(
                    f"prior.{key} must be in (0, {high:g}], got {value}", "prior", key
                )
            values[key] = value
    return ModelPrior(**values)


def _parse_probe(reader: _Reader, table: dict[str, Any]) -> Probe:
    reader.keys(table, {"tcp", "radius"}, "[probe]", "probe")
    tcp = reader.vector(table, "tcp", 3, "probe", "probe")
    length = _length(tcp)
    if length > MAX_TCP:
        raise reader.fail(
            f"probe.tcp is {length:.4g} m from the flange, more than "
            f"{MAX_TCP} m (metres expected, not millimetres)",
            "probe",
            "tcp",
        )
    radius = reader.number(table, "radius", "probe", "probe")
    low, high = PROBE_RADIUS
    if not low <= radius < high:
        raise reader.fail(
            f"probe.radius must be in [{low}, {high}) m, got {radius}", "probe", "radius"
        )
    return Probe(tcp, radius)


def _parse_robot(reader: _Reader, table: dict[str, Any], base_dir: Path | None) -> RobotModel:
    reader.keys(table, {"model", "urdf", "tip_frame"}, "[robot]", "robot")
    if ("model" in table) == ("urdf" in table):
        raise reader.fail("[robot] needs exactly one of 'model' or 'urdf'", "robot")
    try:
        if "model" in table:
            return dh_model(str(table["model"]))
        urdf = Path(str(table["urdf"]))
        if not urdf.is_absolute():
            urdf = (base_dir or Path(".")) / urdf
        return from_urdf(urdf, str(table.get("tip_frame", "tool0")))
    except ModelError as exc:
        key = "model" if "model" in table else "urdf"
        raise reader.fail(f"{exc.source}: {exc.problem}", "robot", key) from exc


def _parse_plate(reader: _Reader, table: Any, index: int) -> Plate:
    where = f"planes[{index}]"
    at = ("planes", index)
    table = reader.table(table, at, where)
    reader.keys(table, {"name", "point", "normal", "size", "estimate"}, where, at)
    raw = table.get("name")
    if not isinstance(raw, str):
        raise reader.fail(f"{where}.name must be a string", at, "name")
    name = plate_name(raw)
    problem = _plate_name_problem(name)
    if problem is not None:
        raise reader.fail(f"{where}.name {problem}", at, "name")
    point = reader.vector(table, "point", 3, where, at)
    if max(abs(float(x)) for x in point) > MAX_DISTANCE:
        raise reader.fail(
            f"{where}.point lies more than {MAX_DISTANCE} m from the robot base "
            "(metres expected, not millimetres)",
            at,
            "point",
        )
    normal = _parse_normal(reader, table, where, at)
    size = DEFAULT_PLATE_SIZE
    if "size" in table:
        extent = reader.vector(table, "size", 2, where, at)
        if min(extent) <= 0:
            raise reader.fail(f"{where}.size must be positive", at, "size")
        if max(extent) > MAX_DISTANCE:
            raise reader.fail(
                f"{where}.size is larger than {MAX_DISTANCE} m (metres expected)", at, "size"
            )
        size = (float(extent[0]), float(extent[1]))
    estimate = table.get("estimate", False)
    if not isinstance(estimate, bool):
        raise reader.fail(f"{where}.estimate must be true or false", at, "estimate")
    return Plate(name=name, point=point, normal=normal, size=size, estimate=estimate)


def _length(vector: np.ndarray) -> float:
    """Return the Euclidean length of ``vector``; 1e300 components do not overflow."""
    return math.hypot(*(float(x) for x in vector))


def _parse_normal(reader: _Reader, table: dict[str, Any], where: str, at: object) -> np.ndarray:
    """Return the plate's unit normal, refusing a length no one means as a direction."""
    normal = reader.vector(table, "normal", 3, where, at)
    low, high = NORMAL_LENGTH
    length = _length(normal)
    if length == 0.0:
        raise reader.fail(f"{where}.normal has zero length", at, "normal")
    if not low <= length <= high:
        raise reader.fail(
            f"{where}.normal has length {length:.3g}, outside [{low:g}, {high:g}]: "
            "give the direction as a unit vector",
            at,
            "normal",
        )
    return normal / float(np.linalg.norm(normal))  # in range now: no overflow
