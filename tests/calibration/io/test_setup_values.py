"""The cell setup's values: plausible numbers, plate names, URDF files; each fault named."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from calibration.errors import SetupError
from calibration.io.export import calibrated_urdf
from calibration.io.setup import load_setup
from calibration.models.robots import dh_model
from tests.support.io_helpers import SETUP, check_error, line_of, replace_line, write

# ---------------------------------------------------------------------------
# Numbers at the boundary: plausible magnitudes, named with their line.

NUMBER_CASES = {
    "huge normal": (
        "normal = [0.0, -0.479, 0.878]",
        "normal = [1e300, 1e300, 0.0]",
        "length 1.41e+300",
    ),
    "tiny normal": ("normal = [0.0, -0.479, 0.878]", "normal = [0, 0, 1e-8]", "length 1e-08"),
    "normal in planes[1]": ("normal = [0.479, 0.0, 0.878]", "normal = [479, 0, 878]", "planes[1]"),
    "point in millimetres": (
        "point = [0.0, -0.45, 0.10]",
        "point = [0, -450, 100]",
        "more than 10",
    ),
    "huge point": ("point = [0.45, 0.0, 0.12]", "point = [1e300, 0, 0]", "planes[1].point lies"),
    "tcp in millimetres": ("tcp = [0.03, 0.0, 0.10]", "tcp = [30, 0, 100]", "probe.tcp is 104.4 m"),
    "huge tcp": (
        "tcp = [0.03, 0.0, 0.10]",
        "tcp = [1e308, 1e308, 1e308]",
        "probe.tcp is 1.732e+308 m",
    ),
    "tiny radius": ("radius = 0.01", "radius = 1e-300", "probe.radius must be in [0.0001, 0.1)"),
    "radius in millimetres": ("radius = 0.01", "radius = 10", "probe.radius must be in"),
    "size in millimetres": ("size = [0.30, 0.30]", "size = [300, 300]", "size is larger than 10"),
}


@pytest.mark.parametrize("case", sorted(NUMBER_CASES))
def test_implausible_numbers_are_refused_with_their_line(tmp_path: Path, case: str) -> None:
    old, new, fragment = NUMBER_CASES[case]
    text = replace_line(SETUP, old, new)
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, fragment, line_of(text, new))


def test_plausible_unnormalised_normals_are_accepted(tmp_path: Path) -> None:
    text = replace_line(SETUP, "normal = [0.0, -0.479, 0.878]", "normal = [0, -1, 2]")
    (plate, _) = load_setup(write(tmp_path, text)).plates
    np.testing.assert_allclose(plate.normal, np.array([0, -1, 2]) / np.sqrt(5), atol=1e-15)


# ---------------------------------------------------------------------------
# Plate names: one rule for the setup and the samples.


@pytest.mark.parametrize(
    ("written", "fragment"),
    [
        ('"   "', "planes[0].name must not be empty"),
        ('"a,b"', "planes[0].name must not contain a comma"),
        ('"pl\\nate"', "planes[0].name must not contain control characters"),
        ('"pl\\tate"', "planes[0].name must not contain control characters"),
        ("5", "planes[0].name must be a string"),
    ],
)
def test_bad_plate_names_are_refused(tmp_path: Path, written: str, fragment: str) -> None:
    text = replace_line(SETUP, 'name = "plate0"', f"name = {written}")
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, fragment, line_of(text, f"name = {written}"))


def test_names_equal_after_stripping_are_duplicates(tmp_path: Path) -> None:
    text = replace_line(SETUP, 'name = "plate1"', 'name = " plate0 "')
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "plate name 'plate0' is used twice", line_of(text, 'name = " plate0 "'))


def test_plate_index_applies_the_name_rule(tmp_path: Path) -> None:
    setup = load_setup(write(tmp_path, SETUP))
    assert setup.plate_index(" plate1\t") == 1
    assert pickle.loads(pickle.dumps(setup)).plate_index("plate1") == 1  # picklable after use
    with pytest.raises(KeyError):
        setup.plate_index("plate2")
    with pytest.raises(TypeError):
        setup.plate_indices["plate9"] = 9  # type: ignore[index]


def test_many_plates_load_and_duplicates_are_found_among_them(tmp_path: Path) -> None:
    # The duplicate check is a set (linear); timed by hand (see the report), not here.
    head = SETUP.split("[[planes]]")[0]
    block = '[[planes]]\nname = "p{}"\npoint = [0.0, -0.45, 0.10]\nnormal = [0.0, 0.0, 1.0]\n'
    text = head + "".join(block.format(i) for i in range(3000))
    setup = load_setup(write(tmp_path, text))
    assert len(setup.plates) == 3000
    assert setup.plate_index("p2999") == 2999
    text += block.format(17)
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "plate name 'p17' is used twice", len(text.splitlines()) - 2)


# ---------------------------------------------------------------------------
# URDF files: every fault names the file (and the joint).


def urdf_cell(tmp_path: Path, urdf: bytes) -> tuple[Path, str]:
    (tmp_path / "arm.urdf").write_bytes(urdf)
    text = replace_line(SETUP, 'model = "ur5"', 'urdf = "arm.urdf"')
    return write(tmp_path, text), text


def nominal_urdf() -> str:
    return calibrated_urdf(dh_model("ur5"), np.zeros(6))


def test_urdf_joint_axis_of_zeros_names_the_joint_and_file(tmp_path: Path) -> None:
    urdf = nominal_urdf()
    elbow = urdf.index('<axis xyz="', urdf.index('name="elbow_joint"'))
    end = urdf.index('"', elbow + len('<axis xyz="'))
    broken = urdf[:elbow] + '<axis xyz="0 0 0' + urdf[end:]
    path, text = urdf_cell(tmp_path, broken.encode())
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(
        info, path, "joint 'elbow_joint': has axis 0 0 0", line_of(text, 'urdf = "arm.urdf"')
    )
    assert str(tmp_path / "arm.urdf") in info.value.problem


def test_urdf_not_utf8_names_its_file_line_and_byte(tmp_path: Path) -> None:
    urdf = nominal_urdf().replace("ur5_calibrated", "ur5_caf\u00e9").encode("latin-1")
    path, text = urdf_cell(tmp_path, urdf)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "not UTF-8 text: byte 0xe9", line_of(text, 'urdf = "arm.urdf"'))
    assert f"{tmp_path / 'arm.urdf'}: " in info.value.problem
    assert "line 2" in info.value.problem


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [
        ('xyz="0 0 0.089159"', 'xyz="0 0 89.159"', "lies 89.16 m from its parent"),
        ('xyz="0 0 0.089159"', 'xyz="0 0 1e200"', "lies 1e+200 m from its parent"),
    ],
)
def test_urdf_implausible_origins_are_refused(tmp_path: Path, old: str, new: str, fragment: str):
    urdf = nominal_urdf()
    assert old in urdf
    path, _ = urdf_cell(tmp_path, urdf.replace(old, new, 1).encode())
    with pytest.raises(SetupError) as info:
        load_setup(path)
    assert fragment in info.value.problem
    assert str(tmp_path / "arm.urdf") in info.value.problem


def test_urdf_that_is_not_xml_is_a_setup_error(tmp_path: Path) -> None:
    path, _ = urdf_cell(tmp_path, b"\x00\x01 not xml")
    with pytest.raises(SetupError, match=r"arm\.urdf: not a URDF: the file holds NUL bytes"):
        load_setup(path)
    path, _ = urdf_cell(tmp_path, b"<robot name='x'><link name='a'/>")
    with pytest.raises(SetupError, match="cannot parse URDF"):
        load_setup(path)
