"""Fixtures of the emulator tests: the example cell, a three-plate cell, planned poses."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.sampler import ContactPoses, sample_contact_poses
from calibration.io.setup import CellSetup, load_setup
from tests.support.cells import EXAMPLE, THREE_PLATES_UR5E, setup_from_text


@pytest.fixture(scope="session")
def cell() -> CellSetup:
    """The example cell of the repository (UR5, one tilted plate, off-axis probe)."""
    return load_setup(EXAMPLE)


@pytest.fixture(scope="session")
def three_plates() -> CellSetup:
    """A UR5e touching a floor, a wall and a ramp."""
    return setup_from_text(THREE_PLATES_UR5E)


@pytest.fixture(scope="session")
def poses(cell: CellSetup) -> ContactPoses:
    """Six planned contacts on the example plate (seeded)."""
    return sample_contact_poses(cell, 6, np.random.default_rng(11))
