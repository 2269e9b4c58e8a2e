"""The setup's [sim] table: read into the emulator's options, checked like the rest of the setup."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from calibration.errors import SetupError
from calibration.io.setup import load_setup
from sim.config import DEFAULT, drift_config, emulator_config
from sim.drift import constant, offsets_at
from sim.emulator import Emulator
from sim.mjcf import COMPLIANCE_STIFFNESS, PlateError
from tests.support.cells import EXAMPLE, EXAMPLES, OFFSETS

REALISTIC = EXAMPLES / "cell_realistic.toml"
FULL = """
[sim]
sensing_rate = 125
encoder_noise = 2e-5
encoder_quantum = 0.0
force_noise = 0.1
contact_time_constant = 0.004
joint_compliance = true
link_errors = [1e-4, -1e-4, 5e-5, 0, 0, 2e-5]

[sim.drift]
thermal_plateau = [1e-4, 0, 0, 0, 0, -1e-4]
thermal_time_constant = 1800
warmup_start = 60
walk_std = 1e-7
walk_interval = 30
seed = 4
"""


def _frame_rows(**changes: float) -> str:
    """Return a TOML frame_errors value of zeros with ``r<i>c<j>=value`` changed."""
    rows = [[0.0] * 6 for _ in range(7)]
    for name, value in changes.items():
        row, column = name[1:].split("c")
        rows[int(row)][int(column)] = value
    return str(rows)


_ROWS_BAD_ROTATION = _frame_rows(r3c4=0.02)
_ROWS_BAD_SHIFT = _frame_rows(r0c1=-0.006)
_ROWS_SHORT = str([[0.0] * 6] * 6 + [[0.0] * 5])


def _setup(tmp_path: Path, extra: str):
    path = tmp_path / "cell.toml"
    path.write_text(EXAMPLE.read_text(encoding="utf-8") + extra, encoding="utf-8")
    return path, load_setup(path)


def test_without_a_sim_table_the_cell_is_the_default(tmp_path):
    _, setup = _setup(tmp_path, "")
    assert emulator_config(setup) == DEFAULT
    assert DEFAULT.sensing_rate == 500.0 and DEFAULT.encoder_noise == 1e-5
    assert DEFAULT.encoder_quantum == 2 * math.pi / 2**20 and DEFAULT.force_noise == 0.05
    assert drift_config(setup, OFFSETS) == constant(OFFSETS)


def test_every_key_reaches_the_emulator(tmp_path):
    _, setup = _setup(tmp_path, FULL)
    config = emulator_config(setup)
    assert (config.sensing_rate, config.encoder_noise, config.encoder_quantum) == (125, 2e-5, 0)
    assert config.force_noise == 0.1
    assert config.scene.contact_solref == (0.004, 1.0)
    assert config.scene.compliance is True
    assert config.scene.link_errors == (1e-4, -1e-4, 5e-5, 0.0, 0.0, 2e-5)
    drift = drift_config(setup, OFFSETS)
    assert drift.initial == tuple(OFFSETS) and drift.thermal_plateau[0] == 1e-4
    assert (drift.thermal_time_constant, drift.warmup_start) == (1800, 60)
    assert (drift.walk_std, drift.walk_interval, drift.seed) == (1e-7, 30, 4)
    # and the emulator built from them runs at 125 Hz with the drift.
    emu = Emulator(setup, drift, np.random.default_rng(0), config)
    assert emu.period == pytest.approx(0.008)
    emu.advance(3600.0)
    assert np.allclose(emu.true_offsets(), offsets_at(drift, emu.time()), atol=1e-12)


def test_the_unknown_key_message_lists_the_allowed_keys(tmp_path):
    _, setup = _setup(tmp_path, "[sim]\nrate = 125\n")
    with pytest.raises(SetupError) as caught:
        emulator_config(setup)
    for key in ("sensing_rate", "encoder_noise", "link_errors", "drift"):
        assert key in caught.value.problem


def test_keys_left_out_keep_their_defaults(tmp_path):
    _, setup = _setup(tmp_path, "[sim]\nsensing_rate = 125.0\n")
    config = emulator_config(setup)
    assert config.sensing_rate == 125.0
    assert config.encoder_noise == DEFAULT.encoder_noise and config.scene == DEFAULT.scene


@pytest.mark.parametrize(
    ("extra", "key_line", "message"),
    [
        ("[sim]\nsensing_rat = 125\n", 2, r"unknown key 'sensing_rat' in \[sim\] \(allowed: c"),
        ("[sim]\nsensing_rate = 125\nencoder_noise = '1'\n", 3, "encoder_noise must be a number"),
        ("[sim]\nsensing_rate = 2000.0\n", 2, r"sensing_rate must be in \(0, 1000\]"),
        ("[sim]\nsensing_rate = 0\n", 2, r"sensing_rate must be in \(0, 1000\]"),
        ("[sim]\nforce_noise = -0.1\n", 2, r"force_noise must be in \[0, 10\]"),
        ("[sim]\nencoder_noise = nan\n", 2, "encoder_noise must be in"),
        ("[sim]\ncontact_time_constant = 0.001\n", 2, r"contact_time_constant must be in \[0.002"),
        ("[sim]\njoint_compliance = 1\n", 2, "joint_compliance must be true or false"),
        ("[sim]\n\nlink_errors = [0.0, 0.0]\n", 3, "link_errors must be a list of 6"),
        ("[sim]\nlink_errors = [0, 0, 0.01, 0, 0, 0]\n", 2, r"link_errors\[2\] must be in"),
        ("[sim.drift]\nwalk_std = 1e-7\nseed = -1\n", 3, "seed must be a non-negative integer"),
        ("[sim.drift]\nknock = 1\n", 2, r"unknown key 'knock' in \[sim.drift\]"),
        ("[sim]\ndrift = {walk_std = true}\n", 2, "walk_std must be a number"),
        ("[sim]\ndrift = 5\n", 2, r"\[sim.drift\] must be a table"),
        (
            "[sim]\nframe_errors = [[0, 0, 0, 0, 0, 0]]\n",
            2,
            r"must be a list of 7 rows of 6 numbers",
        ),
        (f"[sim]\nframe_errors = {_ROWS_BAD_ROTATION}\n", 2, r"frame_errors\[3\]\[4\] must be in"),
        (
            f"[sim]\nframe_errors = {_ROWS_BAD_SHIFT}\n",
            2,
            r"frame_errors\[0\]\[1\] must be in \[-0.005",
        ),
        (f"[sim]\nframe_errors = {_ROWS_SHORT}\n", 2, r"list of 7 rows of 6 numbers \[dx, dy"),
        (
            "[sim]\njoint_compliance = true\njoint_stiffness = [2e5, 2e5, 1e5, 2e4, 2e4, 10]\n",
            3,
            r"joint_stiffness\[5\] must be in \[1000, 1e\+07\], got 10",
        ),
        ("[sim]\njoint_stiffness = [1e5, 1e5, 1e5, 1e4, 1e4, 1e4]\n", 2, "needs joint_compliance"),
        ("[sim.plates.plate0]\nshift = 0.1\n", 2, r"sim.plates.plate0.shift must be in \[-0.05"),
        ("[sim.plates.plate0]\nshift = 0.0\ntilt = [0.01]\n", 3, "tilt must be a list of 2"),
        ("[sim.plates.plate0]\ntilt = [0.01, 0.06]\n", 2, r"tilt\[1\] must be in \[-0.05, 0.05\]"),
        ("[sim.plates.wall]\nshift = 0.01\n", 1, r"unknown plate 'wall' in \[sim.plates\] \(the"),
        ("[sim.plates.plate0]\nturn = 0.01\n", 2, r"unknown key 'turn' in \[sim.plates.plate0\]"),
        ("[sim]\nplates = 3\n", 2, r"\[sim.plates\] must be a table of \[sim.plates.<plate"),
    ],
)
def test_a_bad_key_names_the_file_and_its_line(tmp_path, extra, key_line, message):
    path, setup = _setup(tmp_path, extra)
    first = len(EXAMPLE.read_text(encoding="utf-8").splitlines())
    with pytest.raises(SetupError, match=message) as caught:
        emulator_config(setup)
        drift_config(setup, OFFSETS)
    assert caught.value.source == str(path)
    assert caught.value.line == first + key_line


def test_a_sim_that_is_not_a_table_is_refused_on_load(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text("sim = 5\n" + EXAMPLE.read_text(encoding="utf-8"), encoding="utf-8")
    with pytest.raises(SetupError, match=r"\[sim\] must be a table") as caught:
        load_setup(path)
    assert caught.value.line == 1


def test_the_realistic_example_cell_is_the_example_cell_with_a_realistic_sim():
    realistic, example = load_setup(REALISTIC), load_setup(EXAMPLE)
    assert realistic.plate_names == example.plate_names
    assert np.array_equal(realistic.plates[0].point, example.plates[0].point)
    assert np.array_equal(realistic.probe.tcp_in_flange, example.probe.tcp_in_flange)
    config = emulator_config(realistic)
    assert config.sensing_rate == 125.0 and config.scene.compliance
    assert config.encoder_noise > 0 and config.scene.link_errors is not None
    assert max(abs(e) for e in config.scene.link_errors) <= 0.5e-3


def test_knocks_in_the_drift_table_reach_the_arm_in_time_order(tmp_path):
    extra = (
        "\n[sim.drift]\nknocks = [{time = 7200.0, delta = [0, 0, 0.005, 0, 0, 0]},"
        " {time = 600, delta = [-0.001, 0, 0, 0, 0, 0]}]\n"
    )
    _, setup = _setup(tmp_path, extra)
    drift = drift_config(setup, OFFSETS)
    assert [k.time for k in drift.knocks] == [600.0, 7200.0]
    np.testing.assert_allclose(offsets_at(drift, 599.0), OFFSETS)
    first, second = np.array([-0.001, 0, 0, 0, 0, 0]), np.array([0, 0, 0.005, 0, 0, 0])
    np.testing.assert_allclose(offsets_at(drift, 601.0), OFFSETS + first)
    np.testing.assert_allclose(offsets_at(drift, 7201.0), OFFSETS + first + second)


@pytest.mark.parametrize(
    ("knocks", "message"),
    [
        ("3", "sim.drift.knocks must be a list of {time, delta}"),
        ("[{time = 60.0}]", r"sim.drift.knocks\[0\] needs delta"),
        ("[{delta = [0, 0, 0, 0, 0, 0.01]}]", r"sim.drift.knocks\[0\] needs time"),
        ("[{time = -1.0, delta = [0, 0, 0, 0, 0, 0]}]", r"knocks\[0\].time must be in \[0"),
        ("[{time = 1.0, delta = [0.5, 0, 0, 0, 0, 0]}]", r"knocks\[0\].delta\[0\] must be in"),
        ("[{time = 1.0, delta = [0, 0, 0]}]", r"knocks\[0\].delta must be a list of 6"),
        ("[{time = 1.0, delta = [0, 0, 0, 0, 0, 0], size = 2}]", "unknown key 'size'"),
    ],
)
def test_a_bad_knock_is_refused_naming_it(tmp_path, knocks, message):
    _, setup = _setup(tmp_path, f"\n[sim.drift]\nknocks = {knocks}\n")
    with pytest.raises(SetupError, match=message):
        drift_config(setup, OFFSETS)


def test_frame_errors_stiffness_and_plate_errors_reach_the_scene(tmp_path):
    extra = (
        f"\n[sim]\njoint_compliance = true\njoint_stiffness = [3e5, 2e5, 1e5, 1e4, 1e4, 5e3]\n"
        f"frame_errors = {_frame_rows(r0c0=1e-4, r6c5=-4e-4)}\n"
        '\n[sim.plates."plate0"]\nshift = -0.003\ntilt = [0.001, 0]\n'
    )
    _, setup = _setup(tmp_path, extra)
    scene = emulator_config(setup).scene
    assert scene.joint_stiffness == (3e5, 2e5, 1e5, 1e4, 1e4, 5e3)
    assert scene.frame_errors is not None and len(scene.frame_errors) == 7
    assert scene.frame_errors[0] == (1e-4, 0, 0, 0, 0, 0)
    assert scene.frame_errors[6] == (0, 0, 0, 0, 0, -4e-4)
    assert scene.plate_errors == (PlateError(name="plate0", shift=-0.003, tilt=(0.001, 0.0)),)
    # none of it is the setup's: the plates, robot and probe are as written
    assert np.array_equal(setup.plates[0].point, load_setup(EXAMPLE).plates[0].point)
    assert DEFAULT.scene.frame_errors is None and DEFAULT.scene.plate_errors == ()
    assert DEFAULT.scene.joint_stiffness == COMPLIANCE_STIFFNESS


def test_a_bad_plate_table_names_its_own_header_line(tmp_path):
    extra = "[sim]\nforce_noise = 0.1\n\n[sim.plates.plate0]\nshift = 0.001\ntilt = 3\n"
    path, setup = _setup(tmp_path, extra)
    first = len(EXAMPLE.read_text(encoding="utf-8").splitlines())
    with pytest.raises(SetupError, match="tilt must be a list of 2 numbers") as caught:
        emulator_config(setup)
    assert (caught.value.source, caught.value.line) == (str(path), first + 6)
