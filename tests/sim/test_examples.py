"""The example cells: each loads and builds its emulated cell; the gauge is what it says."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from calibration.design.sampler import ContactPoses, sample_contact_poses
from calibration.io.setup import load_setup
from calibration.probing.procedure import probe_contacts
from sim.config import drift_config, emulator_config
from sim.emulator import Emulator, EmulatorConfig
from tests.support.cells import EXAMPLES, OFFSETS

# examples/zerocal.toml is the service's configuration, not a cell
# (tests/service/config loads it); every other TOML file there is a cell.
CELLS = sorted(p for p in EXAMPLES.glob("*.toml") if p.name != "zerocal.toml")


def test_the_examples_include_the_new_cells():
    names = {p.name for p in CELLS}
    assert {
        "cell.toml",
        "cell_realistic.toml",
        "cell_three_plates.toml",
        "cell_gauge.toml",
    } <= names


@pytest.mark.parametrize("path", CELLS, ids=lambda p: p.name)
def test_every_example_cell_loads_and_builds_its_emulated_cell(path: Path):
    setup = load_setup(path)
    config = emulator_config(setup)
    # Building the emulator compiles the MuJoCo scene and runs a first tick:
    # any MuJoCo warning or instability there raises.
    emulator = Emulator(setup, drift_config(setup, OFFSETS), np.random.default_rng(0), config)
    emulator.advance(0.05)
    assert np.all(np.isfinite(emulator.read_joints()))
    assert len(emulator.true_plates()) == len(setup.plates)


@pytest.mark.parametrize("name", ["cell_three_plates.toml", "cell_gauge.toml"])
def test_the_frame_errors_are_of_a_factory_calibrations_size(name: str):
    errors = np.array(emulator_config(load_setup(EXAMPLES / name)).scene.frame_errors)
    assert errors.shape == (7, 6)
    translation, rotation = np.abs(errors[:, :3]), np.abs(errors[:, 3:])
    assert translation.min() >= 1e-4 and translation.max() <= 2.5e-4
    assert rotation.min() >= 3e-4 and rotation.max() <= 4.5e-4
    for row in errors:  # mixed signs on every row, in both parts
        assert np.any(row[:3] > 0) and np.any(row[:3] < 0)
        assert np.any(row[3:] > 0) and np.any(row[3:] < 0)


def test_the_gauge_example_is_the_three_plate_cell_and_a_step_gauge():
    gauge, three = (
        load_setup(EXAMPLES / "cell_gauge.toml"),
        load_setup(EXAMPLES / "cell_three_plates.toml"),
    )
    assert gauge.plate_names == (*three.plate_names, "gauge_low", "gauge_high")
    for a, b in zip(gauge.plates, three.plates, strict=False):
        assert np.array_equal(a.point, b.point) and np.array_equal(a.normal, b.normal)
    assert emulator_config(gauge).scene.frame_errors == emulator_config(three).scene.frame_errors
    (known,) = gauge.distances
    low, high = gauge.plates[known.first], gauge.plates[known.second]
    assert (low.name, high.name) == ("gauge_low", "gauge_high")
    assert low.estimate and high.estimate
    assert (known.distance, known.std) == (0.15, 2e-6)


def test_the_true_gauge_is_moved_and_tilted_but_keeps_its_length():
    setup = load_setup(EXAMPLES / "cell_gauge.toml")
    (known,) = setup.distances
    emulator = Emulator(setup, OFFSETS, np.random.default_rng(0), emulator_config(setup))
    plates = emulator.true_plates()
    low, high = plates[known.first], plates[known.second]
    said = setup.plates[known.first]
    assert np.allclose(low.normal, high.normal, atol=1e-15)  # one rigid piece
    assert 1e-3 < np.arccos(low.normal @ said.normal) < 2e-3  # tilted from the guess
    assert 2e-3 <= (low.point - said.point) @ said.normal <= 5e-3  # a few mm off
    true_length = float(low.normal @ (high.point - low.point))
    assert abs(true_length - known.distance) < 1e-6
    # the plates not listed in [sim.plates] are where the setup says
    for true, plate in zip(plates[:3], setup.plates[:3], strict=True):
        assert np.array_equal(true.point, plate.point) and np.array_equal(true.normal, plate.normal)


def test_the_arm_touches_both_gauge_faces_where_they_really_are():
    setup = load_setup(EXAMPLES / "cell_gauge.toml")
    (known,) = setup.distances
    # The example's arm and plates, noise off: contacts within the compliance's
    # deflection (tens of micrometres at 5 N) of the true faces.
    config = replace(EmulatorConfig(), scene=emulator_config(setup).scene)
    emulator = Emulator(setup, OFFSETS, np.random.default_rng(0), config)
    plan = sample_contact_poses(setup, 30, np.random.default_rng(5))
    on_gauge = np.flatnonzero(np.isin(plan.plate_index, [known.first, known.second]))
    assert set(plan.plate_index[on_gauge]) == {known.first, known.second}
    rows = on_gauge[:6]
    gauge_plan = ContactPoses(
        plan.plate_index[rows], plan.q[rows], plan.tcp[rows], plan.approach[rows]
    )
    result = probe_contacts(emulator, setup, gauge_plan)
    assert result.aborted is None and len(result) == 6, [str(f.error) for f in result.failures]
    plates = emulator.true_plates()
    tcp = emulator.true_tcp(result.q_read)
    for row, plate in enumerate(result.plate_index):
        true = plates[plate]
        height = tcp[row] @ true.normal - true.plane_height(setup.probe.radius)
        assert abs(height) < 60e-6
