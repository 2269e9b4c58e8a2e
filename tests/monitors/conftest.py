"""Fixtures of the monitor tests: the three-plate UR5e cell and its working-volume metric."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.io.setup import CellSetup
from monitors.accuracy import cell_metric
from tests.support.cells import THREE_PLATES_UR5E, setup_from_text


@pytest.fixture(scope="session")
def three_plates() -> CellSetup:
    """A UR5e touching a floor, a wall and a ramp: all six offsets identifiable."""
    return setup_from_text(THREE_PLATES_UR5E)


@pytest.fixture(scope="session")
def metric(three_plates: CellSetup) -> np.ndarray:
    """The working-volume metric M of the three-plate cell (300 seeded configurations)."""
    return cell_metric(three_plates, np.random.default_rng(0))
