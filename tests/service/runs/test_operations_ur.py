"""A stored ``--driver ur`` robot checked and calibrated through the UR driver, over loopback.

No arm is here: the robot is the emulated UR controller (``sim.ur_controller``)
in its own process; ur-rtde's real receive interface reads its RTDE stream, and
the control and dashboard are the stand-ins of ``tests/service/ur_loopback.py``
(ur-rtde's control interface needs a controller that runs URScript). What is
tested is the service's path to a UR arm: the robot's address from the store,
the driver's connection and its release, contacts and versions written as for
an emulated arm.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import select

from service.commands.robot import robot_add
from service.drivers.ur import RECEIVE_VARIABLES, UrRobot
from service.runs.context import open_store
from service.runs.journal import Request
from service.runs.operations import Operations
from service.store import registry
from service.store.models import Contact, Requester
from tests.support.cells import EXAMPLE, OFFSETS
from tests.support.ur_loopback import StandInControl, StandInDashboard, emulated_ur
from tests.support.ur_rtde_required import require_rtde_receive

# ur-rtde's ports are fixed (RTDE 30004): make test runs these after the others, serially.
pytestmark = pytest.mark.ur_ports

rtde_receive = require_rtde_receive()
T0 = datetime(2026, 12, 15, 8, 0, tzinfo=UTC)
OPERATOR = Request(Requester.OPERATOR, "ana", "check over the UR driver")


def test_a_ur_robot_is_checked_and_calibrated_through_its_driver(tmp_path: Path):
    config = tmp_path / "robot.toml"
    config.write_text("[calibration]\ncontacts = 16\n", encoding="utf-8")
    connected: list[StandInControl] = []
    with emulated_ur(EXAMPLE, OFFSETS, speedup=30.0) as server:

        def connect(host: str) -> UrRobot:
            assert host == "127.0.0.1"  # the address the store keeps
            receive = rtde_receive.RTDEReceiveInterface(host, 500.0, RECEIVE_VARIABLES)
            control = StandInControl(server.command_port)
            connected.append(control)
            return UrRobot(
                host, receive=receive, control=control, dashboard=StandInDashboard(control)
            )

        with open_store(
            f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}, clock=lambda: T0
        ) as store:
            robot_add(
                store,
                "ur1",
                setup=EXAMPLE,
                driver="ur",
                host="127.0.0.1",
                who="ana",
                config_path=config,
            )
            ops = Operations(store.engine, clock=lambda: T0, ur_factory=connect)
            check = ops.run_check("ur1", 3, request=OPERATOR)
            calibration = ops.run_calibration("ur1", request=OPERATOR)
            with store.sessions() as session:
                stored = session.scalars(select(Contact).where(Contact.run_id == check.run)).all()
                active = registry.active_version(session, "ur1")
    assert len(check.residuals_m) == 3 and check.rms_m > 2e-4  # a few mrad off: tenths of a mm
    assert [c.role for c in stored] == ["check"] * 3
    assert calibration.activated and active.version == 1
    assert np.max(np.abs(active.offsets - OFFSETS)) < 5e-4
    assert len(connected) == 2 and all(c._sock is None for c in connected)  # released each time
