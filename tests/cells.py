"""Cell setups used across the calibration tests, built in memory."""

from __future__ import annotations

import tomllib
from pathlib import Path

from calibration.setup import CellSetup, parse_setup

# The example cell of the repository: a UR5, one tilted plate, a probe 30 mm off axis.
TILTED_OFF_AXIS = (Path(__file__).resolve().parents[1] / "examples" / "cell.toml").read_text()

HORIZONTAL_AXIAL = """
[robot]
model = "ur5"
[probe]
tcp = [0.0, 0.0, 0.10]
radius = 0.01
[[planes]]
name = "table"
point = [0.4, 0.0, 0.05]
normal = [0.0, 0.0, 1.0]
size = [0.30, 0.30]
"""

THREE_PLATES = """
[robot]
model = "ur5"
[probe]
tcp = [0.02, 0.01, 0.12]
radius = 0.01
[[planes]]
name = "floor"
point = [0.45, 0.0, 0.05]
normal = [0.0, 0.0, 1.0]
size = [0.25, 0.25]
[[planes]]
name = "wall"
point = [0.0, 0.55, 0.35]
normal = [0.0, -1.0, 0.0]
size = [0.25, 0.25]
[[planes]]
name = "ramp"
point = [-0.35, -0.35, 0.15]
normal = [-0.4, -0.4, 0.82]
size = [0.25, 0.25]
"""


def cell(text: str, **plate_overrides: dict[str, object]) -> CellSetup:
    """Return the setup of ``text``, with per-plate key overrides by plate name."""
    doc = tomllib.loads(text)
    for plate in doc["planes"]:
        plate.update(plate_overrides.get(plate["name"], {}))
    return parse_setup(doc, "<test>", text)
