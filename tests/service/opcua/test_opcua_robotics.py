"""The robots' MotionDevices, shaped after OPC 40010-1, read by a real asyncua client.

One server per backend (SQLite file, PostgreSQL) for the module, as in
test_opcua_server.py; what it shows is compared with the status read model.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from service.commands.robot import robot_add
from service.opcua.robotics import ARTICULATED_ROBOT, AXIS_PARAMETERS
from service.runs.controller_inputs import report_event
from service.runs.status import robot_status
from service.store import registry
from tests.service.opcua.conftest import Cell, robot_node, run, serving
from tests.support.cells import EXAMPLE
from tests.support.versions import candidate


@pytest.fixture(scope="module")
def cell(module_database_url: str) -> Iterator[Cell]:
    with serving(module_database_url) as served:
        for name in ("values", "fresh", "axes"):
            robot_add(served.store, name, setup=EXAMPLE, driver="sim", who="test")
        report_event(served.store, served.monitor, "values", "power_cycle", at=None, who="test")
        served.thread.refresh()
        yield served


def test_each_robot_has_a_manipulator_with_six_axes_shaped_after_robotics(cell):
    """OPC 40010-1's MotionDevices/<device>/Axes/<axis>/ParameterSet, with zerocal's values."""

    async def read(robot: str) -> dict[str, object]:
        async with cell.client() as client:
            idx, node = await robot_node(client, robot)
            arm = await node.get_child([f"{idx}:MotionDevices", f"{idx}:Manipulator"])
            props = {
                p: await (await arm.get_child(f"{idx}:{p}")).read_value()
                for p in (
                    "Manufacturer",
                    "Model",
                    "SerialNumber",
                    "ProductCode",
                    "MotionDeviceCategory",
                )
            }
            axes = await arm.get_child(f"{idx}:Axes")
            names = sorted([(await a.read_browse_name()).Name for a in await axes.get_children()])
            shown = {}
            for name in names:
                axis = await axes.get_child(f"{idx}:{name}")
                values = {
                    "MotionProfile": await (
                        await axis.get_child(f"{idx}:MotionProfile")
                    ).read_value()
                }
                for parameter, *_ in AXIS_PARAMETERS:
                    var = await axis.get_child([f"{idx}:ParameterSet", f"{idx}:{parameter}"])
                    data = await var.read_data_value(raise_on_bad_status=False)
                    values[parameter] = (
                        data.Value.Value if data.StatusCode.is_good() else data.StatusCode.name
                    )
                shown[name] = values
            device_type = await client.get_node(await arm.read_type_definition()).read_browse_name()
            return {"props": props, "axes": shown, "type": device_type.Name}

    seen = run(read("values"))
    with cell.store.sessions() as session:
        status = robot_status(
            session, cell.monitor, "values", cell.config.policy("values"), cell.clock()
        )
    assert seen["type"] == "MotionDeviceType"
    props = seen["props"]
    assert (props["Manufacturer"].Text, props["Model"].Text) == ("Universal Robots", "ur5")
    assert (props["SerialNumber"], props["ProductCode"]) == ("", "")  # zerocal does not know them
    assert props["MotionDeviceCategory"] == ARTICULATED_ROBOT == 1
    assert list(seen["axes"]) == [f"Axis{j}" for j in range(1, 7)]
    acc = status.accuracy
    assert acc is not None
    for j, axis in enumerate(seen["axes"].values()):
        assert axis["MotionProfile"] == 1  # ROTARY
        assert axis["ZeroOffsetRad"] == float(status.active.offsets[j])
        assert axis["ZeroOffsetStdRad"] == "BadNoData"  # version 0, the nominal model
        assert axis["Monitored"] == bool(acc.monitored[j])
        for name, values in (
            ("EstimatedOffsetErrorRad", acc.offset_error_rad),
            ("EstimatedOffsetErrorStdRad", acc.offset_error_std_rad),
        ):
            assert axis[name] == ("BadNoData" if values[j] is None else values[j]), name
    fresh = run(read("fresh"))["axes"]
    assert {a["Monitored"] for a in fresh.values()} == {"BadWaitingForInitialData"}
    assert {a["EstimatedOffsetErrorRad"] for a in fresh.values()} == {"BadWaitingForInitialData"}
    # A calibrated version: each axis's std is the square root of its variance (NaN: no data).
    std = [1e-4, 2e-4, 3e-4, 4e-4, 5e-4, float("nan")]
    with cell.store.sessions.begin() as session:
        offsets = [1e-3, -2e-3, 0.0, 5e-4, 0.0, 0.0]
        covariance = np.diag(np.square(std))
        made = candidate(
            session,
            "axes",
            offsets,
            cell.clock,
            covariance=covariance,
            verdict={"ok": True, "reasons": []},
        )
        registry.activate(
            session, "axes", made.version, who="test", reason="a test", clock=cell.clock
        )
    cell.thread.refresh()
    calibrated = run(read("axes"))["axes"]
    assert [a["ZeroOffsetRad"] for a in calibrated.values()] == [1e-3, -2e-3, 0.0, 5e-4, 0.0, 0.0]
    shown_std = [a["ZeroOffsetStdRad"] for a in calibrated.values()]
    assert shown_std[:5] == pytest.approx(std[:5], rel=1e-12) and shown_std[5] == "BadNoData"
