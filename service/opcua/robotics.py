"""The robots' motion devices in OPC UA, shaped after OPC 40010-1 (OPC UA for Robotics).

Each robot object (:mod:`service.opcua.model`) also has
``MotionDevices/Manipulator``, a ``MotionDeviceType`` (zerocal's, like the
others): ``Manufacturer``, ``Model``, ``SerialNumber``, ``ProductCode``,
``MotionDeviceCategory`` (1, ARTICULATED_ROBOT, of the specification's
enumeration) and ``Axes`` with ``Axis1`` .. ``Axis6`` (``AxisType``:
``MotionProfile`` 1, ROTARY). An axis's ``ParameterSet`` holds what zerocal
knows of that joint (:data:`AXIS_PARAMETERS`): the active version's zero
offset, its standard deviation (``BadNoData`` for a version without a
covariance, the nominal model), whether the drift monitor tracks it, and
the monitor's estimate of its offset error now with its std (``BadNoData``
for a joint not monitored; all three ``BadWaitingForInitialData`` before the
first estimate). The specification's ``ActualPosition``, ``PowerTrains``,
``Controllers`` and ``SafetyStates`` are not there: zerocal does not read
the arm continuously and knows nothing of its drives or safety.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass

from asyncua import Node, Server, ua

from calibration.models.ur_dh import BUILTIN_MODELS
from service.opcua.model import data_value, numeric_id, status_code, string_id
from service.runs.status import RobotStatus

# OPC 40010-1's MotionDeviceCategoryEnumeration and AxisMotionProfileEnumeration values.
ARTICULATED_ROBOT = 1
ROTARY = 1
AXES = 6
UR_MANUFACTURER = "Universal Robots"
DEVICE_PROPERTIES = ("Manufacturer", "Model", "SerialNumber", "ProductCode", "MotionDeviceCategory")
V = ua.VariantType
# name, type, description: each axis's ParameterSet (AxisType's, shaped after 40010-1).
AXIS_PARAMETERS: tuple[tuple[str, ua.VariantType, str], ...] = (
    ("ZeroOffsetRad", V.Double, "the active version's offset of this joint [rad]"),
    ("ZeroOffsetStdRad", V.Double, "its standard deviation [rad]; no data for the nominal model"),
    ("Monitored", V.Boolean, "whether the drift monitor tracks this joint's offset"),
    (
        "EstimatedOffsetErrorRad",
        V.Double,
        "the joint's estimated offset error now, true minus active [rad]",
    ),
    ("EstimatedOffsetErrorStdRad", V.Double, "its standard deviation [rad]"),
)


@dataclass(frozen=True)
class RoboticsTypes:
    """The two types of OPC 40010-1's shape we declared."""

    device: Node  # MotionDeviceType
    axis: Node  # AxisType


async def declare_robotics_types(server: Server, idx: int) -> RoboticsTypes:
    """Declare MotionDeviceType and AxisType in namespace ``idx`` (see the module docstring)."""
    base = server.get_node(numeric_id(ua.ObjectIds.BaseObjectType))
    device = await base.add_object_type(
        string_id("MotionDeviceType", idx), f"{idx}:MotionDeviceType"
    )
    for name in DEVICE_PROPERTIES:
        kind = {"Manufacturer": V.LocalizedText, "Model": V.LocalizedText}.get(name, V.String)
        kind = V.Int32 if name == "MotionDeviceCategory" else kind
        default = ua.LocalizedText("") if kind == V.LocalizedText else ua.get_default_value(kind)
        prop = await device.add_property(
            string_id(f"MotionDeviceType.{name}", idx), f"{idx}:{name}", default, varianttype=kind
        )
        await prop.set_modelling_rule(True)
    axes = await device.add_folder(string_id("MotionDeviceType.Axes", idx), f"{idx}:Axes")
    await axes.set_modelling_rule(True)
    axis = await base.add_object_type(string_id("AxisType", idx), f"{idx}:AxisType")
    profile = await axis.add_property(
        string_id("AxisType.MotionProfile", idx), f"{idx}:MotionProfile", 0, varianttype=V.Int32
    )
    await profile.set_modelling_rule(True)
    parameters = await axis.add_object(
        string_id("AxisType.ParameterSet", idx), f"{idx}:ParameterSet"
    )
    for name, kind, description in AXIS_PARAMETERS:
        var = await parameters.add_variable(
            string_id(f"AxisType.ParameterSet.{name}", idx),
            f"{idx}:{name}",
            ua.get_default_value(kind),
            varianttype=kind,
        )
        await var.write_attribute(
            ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(description)))
        )
        await var.set_modelling_rule(True)
    await parameters.set_modelling_rule(True)
    return RoboticsTypes(device=device, axis=axis)


async def add_manipulator(
    types: RoboticsTypes, robot: Node, name: str, idx: int
) -> dict[str, ua.NodeId]:
    """Add ``MotionDevices/Manipulator`` with its six axes to ``robot``; return their variables."""
    devices = await robot.add_folder(
        string_id(f"robot:{name}.MotionDevices", idx), f"{idx}:MotionDevices"
    )
    arm = await devices.add_object(
        string_id(f"robot:{name}.Manipulator", idx),
        f"{idx}:Manipulator",
        objecttype=types.device.nodeid,
    )
    variables = {
        f"Manipulator.{p}": (await arm.get_child(f"{idx}:{p}")).nodeid for p in DEVICE_PROPERTIES
    }
    axes = await arm.get_child(f"{idx}:Axes")
    for j in range(1, AXES + 1):
        axis = await axes.add_object(
            string_id(f"robot:{name}.Axis{j}", idx), f"{idx}:Axis{j}", objecttype=types.axis.nodeid
        )
        await (await axis.get_child(f"{idx}:MotionProfile")).write_value(
            ua.Variant(ROTARY, V.Int32)
        )
        for parameter, *_ in AXIS_PARAMETERS:
            node = await axis.get_child([f"{idx}:ParameterSet", f"{idx}:{parameter}"])
            variables[f"Axis{j}.{parameter}"] = node.nodeid
    return variables


def axis_values(status: RobotStatus) -> dict[str, ua.DataValue]:
    """Return the axes' ParameterSet values for ``status`` (see :data:`AXIS_PARAMETERS`)."""
    acc, std = status.accuracy, status.active.std
    t = acc.t if acc is not None else None
    out = {}
    for j in range(AXES):
        axis = f"Axis{j + 1}"
        out[f"{axis}.ZeroOffsetRad"] = data_value(float(status.active.offsets[j]), V.Double, t)
        sigma = None if std is None else float(std[j])
        out[f"{axis}.ZeroOffsetStdRad"] = (
            data_value(sigma, V.Double, t)
            if sigma is not None and math.isfinite(sigma)
            else _bad(ua.StatusCodes.BadNoData)
        )
        if acc is None:
            waiting = ("Monitored", "EstimatedOffsetErrorRad", "EstimatedOffsetErrorStdRad")
            out |= {f"{axis}.{n}": _bad(ua.StatusCodes.BadWaitingForInitialData) for n in waiting}
            continue
        out[f"{axis}.Monitored"] = data_value(bool(acc.monitored[j]), V.Boolean, t)
        for name, values in (
            ("EstimatedOffsetErrorRad", acc.offset_error_rad),
            ("EstimatedOffsetErrorStdRad", acc.offset_error_std_rad),
        ):
            value = values[j] if j < len(values) else None
            out[f"{axis}.{name}"] = (
                _bad(ua.StatusCodes.BadNoData) if value is None else data_value(value, V.Double, t)
            )
    return out


def device_values(model: str) -> dict[str, ua.DataValue]:
    """Return the Manipulator's properties for an arm of ``model`` ("" when not known)."""
    maker = UR_MANUFACTURER if model in BUILTIN_MODELS else ""
    return {
        "Manipulator.Manufacturer": ua.DataValue(ua.Variant(ua.LocalizedText(maker, "en"))),
        "Manipulator.Model": ua.DataValue(ua.Variant(ua.LocalizedText(model, "en"))),
        "Manipulator.SerialNumber": ua.DataValue(ua.Variant("", V.String)),
        "Manipulator.ProductCode": ua.DataValue(ua.Variant("", V.String)),
        "Manipulator.MotionDeviceCategory": ua.DataValue(ua.Variant(ARTICULATED_ROBOT, V.Int32)),
    }


def arm_model(setup_toml: str) -> str:
    """Return the ``[robot] model`` of a stored setup ("" for a URDF arm or an unreadable one)."""
    try:
        robot = tomllib.loads(setup_toml).get("robot", {})
    except tomllib.TOMLDecodeError:
        return ""
    model = robot.get("model") if isinstance(robot, dict) else None
    return model if isinstance(model, str) else ""


def _bad(code: int) -> ua.DataValue:
    return ua.DataValue(ua.Variant(None), StatusCode=status_code(code))
