"""Loading the cell setup (TOML): structure, syntax, valid forms; faults with file and line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from calibration.errors import SetupError
from calibration.io.export import calibrated_urdf
from calibration.io.setup import DEFAULT_PLATE_SIZE, load_setup
from calibration.models.kinematics import chain_state
from calibration.models.robots import BUILTIN_MODELS, dh_model
from tests.support.io_helpers import EXAMPLES, SETUP, check_error, line_of, replace_line, write

# ---------------------------------------------------------------------------
# Cell setup: bad input. Each case: the line to replace, its replacement
# (which may span several lines), the problem fragment, and the line (by its
# text) that the error must point at, or None when there is no single line.

SETUP_CASES = {
    "unknown key top-level": (
        "[robot]",
        "version = 2\n[robot]",
        "unknown key 'version'",
        "version = 2",
    ),
    "unknown key in robot": (
        'model = "ur5"',
        'model = "ur5"\nvendor = "UR"',
        "unknown key 'vendor' in [robot]",
        'vendor = "UR"',
    ),
    "unknown key in probe": (
        "radius = 0.01",
        "radius = 0.01\ndiameter = 0.02",
        "unknown key 'diameter' in [probe]",
        "diameter = 0.02",
    ),
    "unknown key in planes[0]": (
        'name = "plate0"',
        'name = "plate0"\ncolour = "red"',
        "unknown key 'colour' in planes[0]",
        'colour = "red"',
    ),
    "unknown key in planes[1]": (
        'name = "plate1"',
        'name = "plate1"\ncolour = "blue"',
        "unknown key 'colour' in planes[1]",
        'colour = "blue"',
    ),
    "both model and urdf": (
        'model = "ur5"',
        'model = "ur5"\nurdf = "arm.urdf"',
        "exactly one of 'model' or 'urdf'",
        "[robot]",
    ),
    "neither model nor urdf": (
        'model = "ur5"',
        'tip_frame = "tool0"',
        "exactly one of 'model' or 'urdf'",
        "[robot]",
    ),
    "unknown built-in model": (
        'model = "ur5"',
        'model = "ur7"',
        "unknown built-in model 'ur7'",
        'model = "ur7"',
    ),
    "missing URDF file": (
        'model = "ur5"',
        'urdf = "missing.urdf"',
        "URDF file not found",
        'urdf = "missing.urdf"',
    ),
    "zero normal in planes[0]": (
        "normal = [0.0, -0.479, 0.878]",
        "normal = [0.0, 0.0, 0.0]",
        "planes[0].normal has zero length",
        "normal = [0.0, 0.0, 0.0]",
    ),
    "zero normal in planes[1]": (
        "normal = [0.479, 0.0, 0.878]",
        "normal = [0, 0, 0]",
        "planes[1].normal has zero length",
        "normal = [0, 0, 0]",
    ),
    "nan in tcp": (
        "tcp = [0.03, 0.0, 0.10]",
        "tcp = [nan, 0.0, 0.10]",
        "probe.tcp holds a NaN or infinite value",
        "tcp = [nan, 0.0, 0.10]",
    ),
    "inf in point": (
        "point = [0.0, -0.45, 0.10]",
        "point = [0.0, inf, 0.10]",
        "planes[0].point holds a NaN or infinite value",
        "point = [0.0, inf, 0.10]",
    ),
    "-inf in planes[1] normal": (
        "normal = [0.479, 0.0, 0.878]",
        "normal = [0.479, -inf, 0.878]",
        "planes[1].normal holds a NaN or infinite value",
        "normal = [0.479, -inf, 0.878]",
    ),
    "nan radius": (
        "radius = 0.01",
        "radius = nan",
        "probe.radius is NaN or infinite",
        "radius = nan",
    ),
    "inf radius": (
        "radius = 0.01",
        "radius = +inf",
        "probe.radius is NaN or infinite",
        "radius = +inf",
    ),
    "nan size": (
        "size = [0.30, 0.30]",
        "size = [nan, 0.30]",
        "planes[0].size holds a NaN or infinite value",
        "size = [nan, 0.30]",
    ),
    "tcp of length 2": (
        "tcp = [0.03, 0.0, 0.10]",
        "tcp = [0.03, 0.10]",
        "probe.tcp must be a list of 3 numbers",
        "tcp = [0.03, 0.10]",
    ),
    "point of length 4": (
        "point = [0.0, -0.45, 0.10]",
        "point = [0.0, -0.45, 0.10, 1.0]",
        "planes[0].point must be a list of 3 numbers",
        "point = [0.0, -0.45, 0.10, 1.0]",
    ),
    "size of length 1": (
        "size = [0.30, 0.30]",
        "size = [0.30]",
        "planes[0].size must be a list of 2 numbers",
        "size = [0.30]",
    ),
    "tcp a scalar": (
        "tcp = [0.03, 0.0, 0.10]",
        "tcp = 0.1",
        "probe.tcp must be a list of 3 numbers",
        "tcp = 0.1",
    ),
    "string in tcp": (
        "tcp = [0.03, 0.0, 0.10]",
        'tcp = [0.03, "a", 0.10]',
        "probe.tcp must hold numbers only",
        'tcp = [0.03, "a", 0.10]',
    ),
    "bool in point": (
        "point = [0.0, -0.45, 0.10]",
        "point = [true, -0.45, 0.10]",
        "planes[0].point must hold numbers only",
        "point = [true, -0.45, 0.10]",
    ),
    "string radius": (
        "radius = 0.01",
        'radius = "small"',
        "probe.radius must be a number",
        'radius = "small"',
    ),
    "zero radius": (
        "radius = 0.01",
        "radius = 0.0",
        "probe.radius must be in [0.0001, 0.1) m",
        "radius = 0.0",
    ),
    "negative radius": (
        "radius = 0.01",
        "radius = -0.01",
        "probe.radius must be in [0.0001, 0.1) m",
        "radius = -0.01",
    ),
    "string estimate": (
        "estimate = false",
        'estimate = "yes"',
        "planes[0].estimate must be true or false",
        'estimate = "yes"',
    ),
    "integer estimate": (
        "estimate = false",
        "estimate = 1",
        "planes[0].estimate must be true or false",
        "estimate = 1",
    ),
    "non-bool estimate in planes[1]": (
        "size = [0.25, 0.20]",
        "size = [0.25, 0.20]\nestimate = 0",
        "planes[1].estimate must be true or false",
        "estimate = 0",
    ),
    "zero size": (
        "size = [0.30, 0.30]",
        "size = [0.30, 0.0]",
        "planes[0].size must be positive",
        "size = [0.30, 0.0]",
    ),
    "negative size": (
        "size = [0.30, 0.30]",
        "size = [-0.30, 0.30]",
        "planes[0].size must be positive",
        "size = [-0.30, 0.30]",
    ),
    "non-positive size in planes[1]": (
        "size = [0.25, 0.20]",
        "size = [0.25, -0.20]",
        "planes[1].size must be positive",
        "size = [0.25, -0.20]",
    ),
}


@pytest.mark.parametrize("case", sorted(SETUP_CASES))
def test_bad_setup_names_file_line_and_problem(tmp_path: Path, case: str) -> None:
    old, new, fragment, target = SETUP_CASES[case]
    text = replace_line(SETUP, old, new)
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, fragment, line_of(text, target))


@pytest.mark.parametrize(
    ("name", "quote"), [("plate0", '"'), ("plate (A)", '"'), ("plate[1", '"'), ("plate0", "'")]
)
def test_duplicate_plate_names_point_at_the_second(tmp_path: Path, name: str, quote: str) -> None:
    written = f"{quote}{name}{quote}"
    text = SETUP.replace('"plate0"', written).replace('"plate1"', written)
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    second = [i + 1 for i, each in enumerate(text.splitlines()) if each == f"name = {written}"]
    assert len(second) == 2
    check_error(info, path, f"plate name {name!r} is used twice", second[1])


@pytest.mark.parametrize("section", ["robot", "probe", "planes"])
def test_missing_section_is_named(tmp_path: Path, section: str) -> None:
    blocks = SETUP.split("\n\n")
    kept = [b for b in blocks if not b.lstrip("[").startswith(section)]
    assert len(kept) < len(blocks)
    path = write(tmp_path, "\n\n".join(kept))
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, f"missing [{section}] section", None)


def test_unknown_top_level_table_names_its_line(tmp_path: Path) -> None:
    text = SETUP + "\n[camera]\nexposure = 0.01\n"
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "unknown key 'camera'", line_of(text, "[camera]"))


@pytest.mark.parametrize("value", ["0.01", "5", '"ur5"'])
@pytest.mark.parametrize("section", ["robot", "probe"])
def test_section_given_as_a_value_is_a_setup_error(
    tmp_path: Path, section: str, value: str
) -> None:
    # A typo such as ``probe = 0.01`` instead of a [probe] table.
    blocks = [b for b in SETUP.split("\n\n") if not b.startswith(f"[{section}]")]
    text = f"{section} = {value}\n\n" + "\n\n".join(blocks)
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    assert info.value.source == str(path)
    assert section in info.value.problem


def test_empty_planes_list(tmp_path: Path) -> None:
    text = 'planes = []\n\n[robot]\nmodel = "ur5"\n\n[probe]\ntcp = [0, 0, 0.1]\nradius = 0.01\n'
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "must list at least one plate", line_of(text, "planes = []"))


def test_invalid_toml_syntax_names_file_and_line(tmp_path: Path) -> None:
    text = replace_line(SETUP, "radius = 0.01", "radius = = 0.01")
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    assert info.value.source == str(path)
    assert "not valid TOML" in info.value.problem
    assert f"line {line_of(text, 'radius = = 0.01')}" in str(info.value)


def test_missing_setup_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.toml"
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "cannot read", None)


def test_setup_not_utf8_is_a_setup_error(tmp_path: Path) -> None:
    path = tmp_path / "cell.toml"
    path.write_bytes(SETUP.encode("utf-8").replace(b"plate0", b"plat\xe90"))
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "not UTF-8 text: byte 0xe9", line_of(SETUP, 'name = "plate0"'))


def test_setup_with_a_byte_order_mark_loads(tmp_path: Path) -> None:
    path = tmp_path / "cell.toml"
    path.write_bytes(b"\xef\xbb\xbf" + SETUP.replace("\n", "\r\n").encode())
    assert load_setup(path).plate_names == ("plate0", "plate1")


# ---------------------------------------------------------------------------
# Cell setup: valid input.


def test_valid_setup_loads_with_normalised_normals(tmp_path: Path) -> None:
    setup = load_setup(write(tmp_path, SETUP))
    assert setup.robot.name == "ur5"
    assert setup.plate_names == ("plate0", "plate1")
    np.testing.assert_array_equal(setup.probe.tcp_in_flange, [0.03, 0.0, 0.10])
    assert setup.probe.radius == 0.01
    for plate, raw in zip(setup.plates, ([0.0, -0.479, 0.878], [0.479, 0.0, 0.878]), strict=True):
        assert np.linalg.norm(plate.normal) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(plate.normal, np.array(raw) / np.linalg.norm(raw), atol=1e-15)
        assert plate.estimate is False
    assert setup.plates[0].size == (0.30, 0.30)
    assert setup.plates[1].size == (0.25, 0.20)
    assert setup.plate_index("plate1") == 1


def test_defaults_and_estimate_true(tmp_path: Path) -> None:
    text = replace_line(SETUP, "size = [0.25, 0.20]", "estimate = true")
    setup = load_setup(write(tmp_path, text))
    assert setup.plates[1].size == DEFAULT_PLATE_SIZE
    assert setup.plates[1].estimate is True
    assert setup.plates[0].estimate is False


def test_example_cell_loads() -> None:
    setup = load_setup(EXAMPLES / "cell.toml")
    assert setup.robot.name == "ur5"
    assert setup.plate_names == ("plate0",)


@pytest.mark.parametrize("model", ["ur3", "ur5", "ur10", "ur3e", "ur5e", "ur10e", "ur16e"])
def test_every_builtin_model_loads(tmp_path: Path, model: str) -> None:
    assert model in BUILTIN_MODELS
    text = replace_line(SETUP, 'model = "ur5"', f'model = "{model}"')
    setup = load_setup(write(tmp_path, text))
    assert setup.robot.name == model
    assert setup.robot.dh is not None
    np.testing.assert_array_equal(setup.robot.joint_in_parent, dh_model(model).joint_in_parent)


def test_urdf_setup_loads_relative_to_the_toml(tmp_path: Path) -> None:
    nominal = dh_model("ur5")
    cell_dir = tmp_path / "cell"
    cell_dir.mkdir()
    (cell_dir / "arm.urdf").write_text(calibrated_urdf(nominal, np.zeros(6)), encoding="utf-8")
    text = replace_line(SETUP, 'model = "ur5"', 'urdf = "arm.urdf"\ntip_frame = "tool0"')
    setup = load_setup(write(cell_dir, text))
    robot = setup.robot
    assert robot.urdf_path == (cell_dir / "arm.urdf").resolve()
    assert robot.tip_frame == "tool0"
    assert robot.joint_names == nominal.joint_names
    rng = np.random.default_rng(11)
    q = rng.uniform(-np.pi, np.pi, (25, 6))
    np.testing.assert_allclose(
        chain_state(robot, q).flange2base, chain_state(nominal, q).flange2base, atol=1e-9
    )
    np.testing.assert_allclose(robot.lower, nominal.lower, atol=1e-9)
    np.testing.assert_allclose(robot.upper, nominal.upper, atol=1e-9)


def test_urdf_setup_with_unknown_tip_frame(tmp_path: Path) -> None:
    (tmp_path / "arm.urdf").write_text(calibrated_urdf(dh_model("ur5"), np.zeros(6)))
    text = replace_line(SETUP, 'model = "ur5"', 'urdf = "arm.urdf"\ntip_frame = "tool9"')
    path = write(tmp_path, text)
    with pytest.raises(SetupError) as info:
        load_setup(path)
    check_error(info, path, "tip frame 'tool9' not in the URDF", line_of(text, 'urdf = "arm.urdf"'))
