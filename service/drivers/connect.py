"""A stored robot's arm for the duration of a run: its emulated arm, or its UR controller.

``driver = "sim"``: the robot's emulated arm in the store
(:func:`service.drivers.emulated.open_arm`), resumed where the last command left
it. ``driver = "ur"``: a :class:`service.drivers.ur.UrRobot` on the robot's
address, disconnected at the end.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from sqlalchemy.orm import Session, sessionmaker

from calibration.io.setup import CellSetup, parse_setup
from calibration.probing.robot import Robot
from service.core.clock import Clock
from service.drivers.emulated import open_arm
from service.drivers.ur import UrRobot
from service.store.models import Driver, RobotRow


def load_stored_setup(robot: RobotRow) -> CellSetup:
    """Return the robot's setup parsed from the text the store keeps (checked at ``robot add``)."""
    return parse_setup(
        tomllib.loads(robot.setup_toml), f"robot {robot.name!r} setup", robot.setup_toml
    )


UrFactory = Callable[[str], UrRobot]


@contextmanager
def connect(
    sessions: sessionmaker[Session],
    robot_id: int,
    setup: CellSetup,
    *,
    clock: Clock,
    ur_factory: UrFactory = UrRobot,
) -> Iterator[Robot]:
    """Yield the arm of stored robot ``robot_id``, released when the block ends.

    ``ur_factory(address)`` connects a UR robot (the tests connect one to the
    emulated controller over loopback: no arm is here).
    """
    with sessions() as session:
        robot = session.get_one(RobotRow, robot_id)
        driver, address = robot.driver, robot.address
    if driver == Driver.SIM:
        with open_arm(sessions, robot_id, setup, clock=clock) as emulator:
            yield emulator
        return
    arm = ur_factory(str(address))
    try:
        yield arm
    finally:
        arm.close()
