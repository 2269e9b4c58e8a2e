"""One contract, two robots: the same probing scenarios on the emulator and on the UR driver.

The UR driver runs over ur-rtde's real receive interface against the
emulated controller process, with the stand-in control (no arm is here).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pytest

from calibration.design.sampler import ContactPoses, sample_contact_poses
from calibration.errors import (
    ContactNotDetected,
    EarlyContact,
    ProtectiveStop,
    RobotConnectionLost,
)
from calibration.io.setup import load_setup
from calibration.probing.procedure import ProbingConfig, probe_contacts
from calibration.probing.robot import ControllerState, Robot
from service.drivers.ur import RECEIVE_VARIABLES, UrRobot
from sim.emulator import Emulator
from sim.faults import (
    ConnectionLossFault,
    ObstacleFault,
    PlateMissingFault,
    ProtectiveStopFault,
    obstacle_before_contact,
)
from tests.support.cells import EXAMPLE, OFFSETS, model_tcp, true_height
from tests.support.ur_loopback import StandInControl, StandInDashboard, emulated_ur
from tests.support.ur_rtde_required import require_rtde_receive

# ur-rtde's ports are fixed (RTDE 30004): make test runs these after the others, serially.
pytestmark = pytest.mark.ur_ports

IN_ORDER = ProbingConfig(reorder=False)


@dataclass
class Cell:
    """A robot under test and the truth behind it (verification only)."""

    robot: Robot
    true_tcp: Any  # readings (n, 6) -> true probe centres (n, 3)
    in_contact: Any  # () -> bool
    inject: Any  # fault -> None


@pytest.fixture(scope="module")
def setup():
    return load_setup(EXAMPLE)


@pytest.fixture(scope="module")
def plan(setup):
    poses = sample_contact_poses(setup, 3, np.random.default_rng(11))
    return poses


@pytest.fixture(params=["emulator", "ur"])
def cell(request, setup):
    if request.param == "emulator":
        emu = Emulator(setup, OFFSETS, np.random.default_rng(0))
        yield Cell(emu, emu.true_tcp, emu.probe_in_contact, emu.inject)
        return
    rtde_receive = require_rtde_receive()
    with emulated_ur(EXAMPLE, OFFSETS) as server:
        receive = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0, RECEIVE_VARIABLES)
        control = StandInControl(server.command_port)
        robot = UrRobot(
            "127.0.0.1", receive=receive, control=control, dashboard=StandInDashboard(control)
        )

        def true_tcp(q):
            return np.array(control.send("true_tcp", q=np.atleast_2d(q).tolist())["tcp"])

        def in_contact():
            return bool(control.send("status")["in_contact"])

        def inject(fault):
            control.send("inject", fault=type(fault).__name__, args=asdict(fault))

        yield Cell(robot, true_tcp, in_contact, inject)
        receive.disconnect()
        control.disconnect()


def _first(plan: ContactPoses, n: int) -> ContactPoses:
    return ContactPoses(plan.plate_index[:n], plan.q[:n], plan.tcp[:n], plan.approach[:n])


def _retracted(cell: Cell, setup) -> bool:
    height = true_height(setup, cell.true_tcp(cell.robot.read_joints()))[0]
    return not cell.in_contact() and height > IN_ORDER.clearance - 0.01


def test_contacts_land_on_the_true_surface(cell, setup, plan):
    result = probe_contacts(cell.robot, setup, plan, config=IN_ORDER)
    assert len(result) == 3 and not result.failures and result.aborted is None
    assert np.max(np.abs(true_height(setup, cell.true_tcp(result.q_read)))) < 20e-6
    # The model error the calibration will see: millimetres, the same on both.
    nominal = true_height(setup, model_tcp(setup, result.q_read))
    assert np.allclose(result.height, nominal, atol=1e-12)
    assert np.all(result.cell_time > 1.0)
    assert _retracted(cell, setup) and cell.robot.state() is ControllerState.READY


def test_missing_plate(cell, setup, plan):
    cell.inject(PlateMissingFault(plate=0))
    result = probe_contacts(cell.robot, setup, _first(plan, 1), config=IN_ORDER)
    assert [type(f.error) for f in result.failures] == [ContactNotDetected]
    assert len(result) == 0 and _retracted(cell, setup)


def test_obstacle(cell, setup, plan):
    tcp = model_tcp(setup, plan.q[0])[0]
    fault = obstacle_before_contact(tcp, plan.approach[0], setup.probe.radius, 0.010)
    cell.inject(ObstacleFault(center=fault.center))
    result = probe_contacts(cell.robot, setup, _first(plan, 1), config=IN_ORDER)
    assert [type(f.error) for f in result.failures] == [EarlyContact]
    assert len(result) == 0 and _retracted(cell, setup)


def test_protective_stop(cell, setup, plan):
    cell.inject(ProtectiveStopFault(approach=0, after_travel=0.002))
    result = probe_contacts(cell.robot, setup, _first(plan, 2), config=IN_ORDER)
    assert isinstance(result.aborted, ProtectiveStop) and len(result) == 0
    assert cell.robot.state() is ControllerState.READY and _retracted(cell, setup)


def test_connection_loss(cell, setup, plan):
    cell.inject(ConnectionLossFault(approach=0, after_travel=0.002))
    result = probe_contacts(cell.robot, setup, _first(plan, 2), config=IN_ORDER)
    assert isinstance(result.aborted, RobotConnectionLost) and len(result) == 0
    assert cell.robot.state() is ControllerState.READY and _retracted(cell, setup)
