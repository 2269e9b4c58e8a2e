"""Cell setups, hidden offsets and truth helpers shared by every test folder.

The one home of the test cells: the calibration, emulator, probing and driver
tests all take their cells from here.
"""

from __future__ import annotations

import tomllib

import numpy as np

from calibration.io.setup import CellSetup, parse_setup
from calibration.models.kinematics import tcp_positions
from tests.support.paths import ROOT

# The example cell of the repository: a UR5, one tilted plate, a probe 30 mm off axis.
EXAMPLES = ROOT / "examples"
EXAMPLE = EXAMPLES / "cell.toml"
TILTED_OFF_AXIS = EXAMPLE.read_text(encoding="utf-8")
# The hidden offsets of the end-to-end scenario [rad].
OFFSETS = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])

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

# The same three plates for a UR5e with a smaller probe: the emulator's
# multi-plate scene (a second arm and probe radius through the MJCF generator).
THREE_PLATES_UR5E = THREE_PLATES.replace('model = "ur5"', 'model = "ur5e"').replace(
    "radius = 0.01\n", "radius = 0.008\n"
)


def setup_from_text(text: str) -> CellSetup:
    """Return the setup of a TOML text."""
    return parse_setup(tomllib.loads(text), "<test>", text)


def cell(text: str, **plate_overrides: dict[str, object]) -> CellSetup:
    """Return the setup of ``text``, with per-plate key overrides by plate name."""
    doc = tomllib.loads(text)
    for plate in doc["planes"]:
        plate.update(plate_overrides.get(plate["name"], {}))
    return parse_setup(doc, "<test>", text)


def true_height(setup: CellSetup, tcp_in_base: np.ndarray, plate: int = 0) -> np.ndarray:
    """Return the probe centre's distance from the true calibration plane [m], shape (n,)."""
    p = setup.plates[plate]
    return np.atleast_2d(tcp_in_base) @ p.normal - p.plane_height(setup.probe.radius)


def model_tcp(setup: CellSetup, q_model: np.ndarray) -> np.ndarray:
    """Return the nominal model's probe centre at model angles ``q_model`` (n, 6)."""
    return tcp_positions(setup.robot, np.atleast_2d(q_model), setup.probe.tcp_in_flange)


def go_above(robot, setup: CellSetup, q_contact: np.ndarray, approach: np.ndarray, distance: float):
    """Bring ``robot`` safely to ``distance`` [m] above a planned contact (model angles (6,)).

    Transit as the probing procedure does it: to 50 mm above, then down. The
    commands are nominal (no offset estimate). Returns the stand-off readings.
    """
    from calibration.design.ik import standoff_joints
    from calibration.design.transit import transit

    q_clear = standoff_joints(setup, q_contact[None], approach[None], 0.05)[0]
    q_stand = standoff_joints(setup, q_contact[None], approach[None], distance)[0]
    waypoints = transit(setup, robot.read_joints(), q_clear)
    if waypoints is None:
        raise AssertionError("no clear transit in a test scenario")
    for q in waypoints:
        robot.move_joints(q, speed=1.5, acceleration=2.5)
    q_stand = q_stand + waypoints[-1] - q_clear
    robot.move_joints(q_stand, speed=1.5, acceleration=2.5)
    return q_stand


# A service config's interfaces for a test process: the API on any free port,
# no OPC UA (its port is fixed), so processes and test workers never collide.
FREE_PORTS = "\n[api]\nport = 0\n\n[opcua]\nenabled = false\n"
