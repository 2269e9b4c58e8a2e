"""The loaders on arbitrary input raise nothing but InputError (a named bad-input error).

Three kinds of input each: arbitrary bytes (mostly rejected at once), a valid
file with a random edit (reaches the checks deep inside), and documents built
from random values in the right shape (wrong types, huge and tiny numbers,
odd names). Any other exception (ValueError, IndexError, a numpy warning
turned error by the test settings, UnicodeDecodeError) is a failure.
"""

from __future__ import annotations

import math
import tempfile
from datetime import datetime
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calibration.errors import InputError
from calibration.io.export import calibrated_urdf
from calibration.io.samples import POSES_MARKER, load_poses, load_samples
from calibration.io.setup import CellSetup, load_setup
from calibration.models.robots import dh_model, from_urdf
from tests.support.cells import TILTED_OFF_AXIS, cell
from tests.support.io_helpers import SETUP

SETTINGS = settings(
    max_examples=200,
    deadline=None,
    database=None,  # nothing written into the work tree
    suppress_health_check=[HealthCheck.too_slow],
)
TWO_PLATES: CellSetup = cell(SETUP)
SAMPLES = (
    "plane,q1,q2,q3,q4,q5,q6,fx,fy,fz,tx,ty,tz,t\n"
    "plate0,0.1,-1.2,1.0,-1.4,1.5,0.2,1,2,-15,0.1,0.2,0,2026-12-14T06:00:00Z\n"
    "plate1,-0.3,-1.0,1.2,-1.6,-1.5,0.4,0,0,-9,0,0,0,2026-12-14T06:00:01+01:00\n"
)
URDF = calibrated_urdf(dh_model("ur5"), np.zeros(6))

# Pieces that people and spreadsheets put into files, and that break parsers.
TOKENS = [
    ",",
    '"',
    "'",
    "\n",
    "\r\n",
    "\t",
    " ",
    "=",
    "[",
    "]",
    "[[",
    "]]",
    "{",
    "}",
    "#",
    ";",
    "\ufeff",
    "\x00",
    "\u00e9",
    "e\u0301",
    "\u00a0",
    "\ud7ff",
    "nan",
    "inf",
    "-inf",
    "1e999",
    "1e-300",
    "1e300",
    "-0",
    "0x10",
    "1_000",
    "true",
    "false",
    "plate0",
    "plate1",
    " plate0",
    "plane",
    "q1",
    "fx",
    "t",
    "Z",
    "2026-12-14T06:00:00",
    "+01:00",
    "0001-01-01T00:00:00+01:00",
    "9999-12-31T23:59:59-01:00",
    "3.2",
    "-6.5",
    "7",
    "model",
    "urdf",
    "ur5",
    "radius",
    "normal",
    "point",
    "size",
    "estimate",
    "name",
    "tcp",
    "probe",
    "robot",
    "planes",
    POSES_MARKER,
]


def edited(text: str) -> st.SearchStrategy[bytes]:
    """Return ``text`` with one to three random edits: replace, insert, delete, truncate."""
    pieces = st.lists(st.sampled_from(TOKENS) | st.text(max_size=6), min_size=0, max_size=4)

    @st.composite
    def build(draw: st.DrawFn) -> bytes:
        out = text
        for _ in range(draw(st.integers(1, 3))):
            start = draw(st.integers(0, len(out)))
            stop = draw(st.integers(start, min(len(out), start + 12)))
            out = out[:start] + "".join(draw(pieces)) + out[stop:]
        data = out.encode("utf-8", "surrogatepass")
        if draw(st.booleans()):
            cut = draw(st.integers(0, len(data)))
            data = data[:cut] + draw(st.binary(max_size=4))
        return data

    return build()


def load_bytes(data: bytes, name: str, loader):
    """Write ``data`` to a fresh file and return ``loader(path)``."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / name
        path.write_bytes(data)
        return loader(path)


def only_input_errors(data: bytes, name: str, loader) -> None:
    try:
        load_bytes(data, name, loader)
    except InputError as error:
        assert str(error)  # a message, with the file named
        assert error.source
        assert error.problem


# ---------------------------------------------------------------------------
# The setup (TOML).

NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**30), 10**30),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, 5e-324, 1.7976931348623157e308]),
)
VALUES = st.recursive(
    NUMBERS | st.booleans() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4),
    max_leaves=8,
)


def toml_value(value: object) -> str:
    """Return ``value`` as TOML text (numbers as TOML writes nan and inf)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        escaped = "".join(
            c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}"
            for c in value
            if not 0xD800 <= ord(c) <= 0xDFFF
        )
        return f'"{escaped}"'
    assert isinstance(value, list)
    return "[" + ", ".join(toml_value(v) for v in value) + "]"


@st.composite
def setup_documents(draw: st.DrawFn) -> bytes:
    """A setup in the right shape whose values are random (vectors mostly of the right size)."""
    vector3 = st.lists(NUMBERS, min_size=3, max_size=3) | VALUES
    robot = draw(st.sampled_from(['model = "ur5"', 'model = "ur9"', "model = 5", ""]))
    probe = {"tcp": draw(vector3), "radius": draw(NUMBERS | VALUES)}
    lines = ["[robot]", robot, "[probe]"]
    lines += [f"{k} = {toml_value(v)}" for k, v in probe.items()]
    for _ in range(draw(st.integers(0, 3))):
        lines.append("[[planes]]")
        plate = {
            "name": draw(
                st.sampled_from(["plate0", " plate0", "plate1", ""]) | st.text(max_size=5)
            ),
            "point": draw(vector3),
            "normal": draw(vector3),
        }
        if draw(st.booleans()):
            plate["size"] = draw(st.lists(NUMBERS, min_size=2, max_size=2) | VALUES)
        if draw(st.booleans()):
            plate["estimate"] = draw(VALUES)
        lines += [f"{k} = {toml_value(v)}" for k, v in plate.items()]
    return ("\n".join(lines) + "\n").encode()


@SETTINGS
@given(st.binary(max_size=600))
def test_setup_from_arbitrary_bytes(data: bytes) -> None:
    only_input_errors(data, "cell.toml", load_setup)


@SETTINGS
@given(edited(SETUP))
def test_setup_with_random_edits(data: bytes) -> None:
    only_input_errors(data, "cell.toml", load_setup)


@SETTINGS
@given(setup_documents())
def test_setup_with_random_values(data: bytes) -> None:
    only_input_errors(data, "cell.toml", load_setup)


# ---------------------------------------------------------------------------
# The samples and planned poses (CSV).

WEIRD = st.sampled_from(TOKENS) | st.text(max_size=6) | NUMBERS.map(repr)


COLUMN_FIELDS = {
    "plane": st.sampled_from(["plate0", "plate1", " plate1 ", "plate0\u00a0"]),
    "q": st.floats(-3.0, 3.0).map(repr) | st.sampled_from(["-3.5", "6.3", "1e-320", " 1.5 "]),
    "f": st.floats(-1e3, 1e3).map(repr),
    "t": st.builds(
        lambda stamp, zone: stamp.isoformat() + zone,
        st.datetimes() | st.sampled_from([datetime.min, datetime.max]),
        st.sampled_from(["Z", "+01:00", "-01:00", "+14:00", "-23:59", ""]),
    ),
}
HEADERS = [
    "plane,q1,q2,q3,q4,q5,q6",
    "plane,q1,q2,q3,q4,q5,q6,t",
    "plane,q1,q2,q3,q4,q5,q6,fx,fy,fz,tx,ty,tz,t",
    "q6,q5,q4,q3,q2,q1,plane",
]


@st.composite
def sample_tables(draw: st.DrawFn) -> bytes:
    """A CSV with a plausible header and rows of mostly valid fields (quoted when needed)."""
    header = draw(st.sampled_from(HEADERS))
    kinds = [{"plane": "plane", "t": "t"}.get(h, h[0]) for h in header.split(",")]

    def field(text: str) -> str:
        return '"' + text.replace('"', '""') + '"' if any(c in text for c in ',"\r\n') else text

    lines = []
    for _ in range(draw(st.integers(1, 6))):
        # A valid row, or one with a single odd field (so rows reach the later checks).
        row = [draw(COLUMN_FIELDS[k]) for k in kinds]
        change = draw(st.integers(0, 2 * len(row)))
        if change < len(row):
            row[change] = draw(WEIRD)
        elif change == len(row):  # a field too many or too few
            row = row[:-1] if draw(st.booleans()) else [*row, "0"]
        lines.append(",".join(field(f) for f in row))
    prefix = draw(st.sampled_from(["", "", "", "\ufeff", POSES_MARKER + "\n"]))
    text = prefix + header + "\n" + "".join(line + "\r\n" for line in lines)
    return text.encode("utf-8", "surrogatepass")


def both_loaders(data: bytes) -> None:
    only_input_errors(data, "samples.csv", lambda path: load_samples(path, TWO_PLATES))
    only_input_errors(data, "poses.csv", lambda path: load_poses(path, TWO_PLATES))


@SETTINGS
@given(st.binary(max_size=600))
def test_samples_from_arbitrary_bytes(data: bytes) -> None:
    both_loaders(data)


@SETTINGS
@given(
    edited(SAMPLES)
    | edited(POSES_MARKER + "\n" + SAMPLES.split(",fx")[0] + "\nplate0,0,0,0,0,0,0\n")
)
def test_samples_with_random_edits(data: bytes) -> None:
    both_loaders(data)


@SETTINGS
@given(sample_tables())
def test_samples_with_random_fields(data: bytes) -> None:
    both_loaders(data)


def test_the_examples_these_start_from_are_valid() -> None:
    """The edited files start valid, so the edits, not the start, make them fail."""
    assert len(load_bytes(SAMPLES.encode(), "s.csv", lambda p: load_samples(p, TWO_PLATES))) == 2
    assert load_bytes(SETUP.encode(), "cell.toml", load_setup).plate_names == ("plate0", "plate1")
    assert load_bytes(URDF.encode(), "arm.urdf", from_urdf).name == "ur5_calibrated"
    assert cell(TILTED_OFF_AXIS).plate_names == ("plate0",)


# ---------------------------------------------------------------------------
# A URDF named by the setup.


@settings(max_examples=100, deadline=None, database=None)
@given(edited(URDF[:900]) | edited(URDF) | st.binary(max_size=300))
def test_urdf_with_random_edits(data: bytes) -> None:
    only_input_errors(data, "arm.urdf", from_urdf)
