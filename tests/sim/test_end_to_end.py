"""End to end on the emulator: probe 40 contacts, solve, and check against the hidden truth."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.sampler import sample_contact_poses
from calibration.identify.solver import solve
from calibration.io.setup import load_setup
from calibration.probing.procedure import probe_contacts
from sim.config import drift_config, emulator_config
from sim.emulator import Emulator, EmulatorConfig
from tests.support.cells import EXAMPLES, OFFSETS


@pytest.mark.slow
def test_forty_contacts_recover_the_hidden_offsets(cell):
    """Stiff contact, 500 Hz, encoder noise on (1e-5 rad), offsets of a few mrad."""
    rng = np.random.default_rng(2026)
    config = EmulatorConfig(sensing_rate=500.0, encoder_noise=1e-5)
    emu = Emulator(cell, OFFSETS, np.random.default_rng(7), config)
    plan = sample_contact_poses(cell, 40, rng)

    probed = probe_contacts(emu, cell, plan)
    assert len(probed) == 40 and not probed.failures and probed.aborted is None

    result = solve(cell, probed.to_samples())
    assert result.identifiable.all()
    error = result.offsets - OFFSETS
    assert np.max(np.abs(error[result.identifiable])) < 5e-4, error

    workspace = sample_contact_poses(cell, 200, rng).q - OFFSETS  # readings over the plate
    before = emu.true_tcp_error(np.zeros(6), workspace)
    after = emu.true_tcp_error(result.offsets, workspace)
    assert before > 1e-3 and after < 2e-4, (before, after)


@pytest.mark.slow
def test_the_realistic_cell_calibrates_down_to_its_link_errors():
    """examples/cell_realistic.toml: CB-series rate, sensor noise, compliance, link errors."""
    setup = load_setup(EXAMPLES / "cell_realistic.toml")
    config = emulator_config(setup)
    rng = np.random.default_rng(2026)
    emu = Emulator(setup, drift_config(setup, OFFSETS), np.random.default_rng(7), config)
    assert emu.period == pytest.approx(1 / 125)
    probed = probe_contacts(emu, setup, sample_contact_poses(setup, 30, rng))
    assert len(probed) == 30 and not probed.failures and probed.aborted is None

    result = solve(setup, probed.to_samples())
    workspace = sample_contact_poses(setup, 200, rng).q - OFFSETS
    before = emu.true_tcp_error(np.zeros(6), workspace)
    after = emu.true_tcp_error(result.offsets, workspace)
    # What joint offsets cannot model: 0.1-0.2 mm on each of six links.
    floor = emu.true_tcp_error(OFFSETS, workspace)
    assert 0.2e-3 < floor < 1e-3, floor
    assert after < 0.5 * before and after > 0.5 * floor, (before, after, floor)
