"""The OPC UA address space of zerocal: its types, one object per robot, their values.

Shaped after OPC 40001-1 (OPC UA for Machinery): the robots are under
``Objects/Machines`` (the specification's entry point), each with an
``Identification`` (``ProductInstanceUri`` only: zerocal does not know the
arm's manufacturer or serial number) and ``MachineryBuildingBlocks`` holding
the two state machines, ``MachineryItemState`` (NotAvailable, OutOfService,
NotExecuting, Executing) and ``MachineryOperationMode`` (None, Maintenance,
Setup, Processing), with the specification's state names and numbers and
``CurrentState`` with its ``Id`` and ``Number``. The companion NodeSet2 files
are not imported (asyncua 2.1 fails on the DI 1.05 model they need), so the
types are zerocal's own, in namespace ``urn:zerocal``: a client that reads
the state by name or number understands them, one that checks the type
against the Machinery namespace does not.

How a robot's status maps (:func:`machinery_of`): a check or a calibration
running is Executing in Maintenance; now inside a planned job, Executing in
Processing; otherwise NotExecuting with no mode. NotAvailable when its status
cannot be read. OutOfService and Setup are never shown: zerocal does not
know when an arm is out of service or being set up.

The robot's own variables (:data:`VARIABLES`) carry the accuracy in mm (the
API's metres times 1000), the active version and the calibration state;
before the robot's first estimate the accuracy variables are
``BadWaitingForInitialData``.

Shaped after OPC 40010-1 (OPC UA for Robotics), each robot object also has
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
first estimate). The
specification's ``ActualPosition``, ``PowerTrains``, ``Controllers`` and
``SafetyStates`` are not there: zerocal does not read the arm continuously
and knows nothing of its drives or safety.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from datetime import datetime
from typing import cast

from asyncua import Node, Server, ua

from calibration.ur_dh import BUILTIN_MODELS
from service.status import RobotState, RobotStatus

NAMESPACE = "urn:zerocal"
# OPC 40001-1's state numbers (MachineryItemState_StateMachineType,
# MachineryOperationModeStateMachineType).
ITEM_STATES = {"NotAvailable": 0, "OutOfService": 1, "NotExecuting": 2, "Executing": 3}
OPERATION_MODES = {"None": 0, "Maintenance": 1, "Setup": 2, "Processing": 3}
NO_CROSSING = -1.0  # SecondsToPredictedCrossing when none is predicted within the horizon
# OPC 40010-1's MotionDeviceCategoryEnumeration and AxisMotionProfileEnumeration values.
ARTICULATED_ROBOT = 1
ROTARY = 1
AXES = 6
UR_MANUFACTURER = "Universal Robots"
DEVICE_PROPERTIES = ("Manufacturer", "Model", "SerialNumber", "ProductCode", "MotionDeviceCategory")
V = ua.VariantType
# name, type, array, description: the variables of every robot object.
VARIABLES: tuple[tuple[str, ua.VariantType, bool, str], ...] = (
    ("CalibrationState", V.String, False, "idle, in_production, checking, calibrating or alert"),
    ("EstimatedErrorMm", V.Double, False, "estimated TCP error over the working volume [mm]"),
    ("ErrorStdMm", V.Double, False, "standard deviation of the estimated TCP error [mm]"),
    ("ErrorUpperBoundMm", V.Double, False, "estimated error + 2 std [mm]"),
    ("ThresholdMm", V.Double, False, "the TCP error the cell tolerates [mm]"),
    ("ProbabilityOverThreshold", V.Double, False, "probability that the error exceeds it now"),
    (
        "SecondsToPredictedCrossing",
        V.Double,
        False,
        "time to the predicted threshold crossing [s]; 0 once passed; "
        "-1 when none is predicted within the horizon",
    ),
    ("ActiveVersion", V.Int32, False, "the active offset version (0: nominal model)"),
    ("ActiveVersionHash", V.String, False, "identity hash of the active version"),
    (
        "ActiveOffsetsRad",
        V.Double,
        True,
        "the active joint offsets, q_model = q_read + offsets [rad]",
    ),
    ("Alerts", V.String, True, "the standing alerts, 'kind: reason'"),
)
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
# name, inputs, outputs (name, type, description): the methods of every robot object.
METHODS: tuple[
    tuple[
        str,
        tuple[tuple[str, ua.VariantType, str], ...],
        tuple[tuple[str, ua.VariantType, str], ...],
    ],
    ...,
] = (
    (
        "ForceCalibration",
        (("Reason", V.String, "why the calibration is forced (required)"),),
        (("RunId", V.Int64, "the planned calibration run the scheduler will serve"),),
    ),
    (
        "ReportEvent",
        (("Kind", V.String, "collision, joint_replaced, power_cycle or protective_stop"),),
        (
            ("EventId", V.Int64, "the recorded controller event"),
            ("Request", V.String, "what it requested: check, calibration, or empty"),
            ("RequestRunId", V.Int64, "the planned run serving the request; -1: none"),
        ),
    ),
)
ACCURACY = frozenset(
    {
        "EstimatedErrorMm",
        "ErrorStdMm",
        "ErrorUpperBoundMm",
        "ProbabilityOverThreshold",
        "SecondsToPredictedCrossing",
    }
)


def string_id(text: str, idx: int) -> ua.NodeId:
    """Return the NodeId ``ns=idx;s=text`` (asyncua's int and str subtypes spelled out)."""
    return ua.NodeId(ua.String(text), ua.Int16(idx))


def numeric_id(number: int) -> ua.NodeId:
    """Return the NodeId ``i=number`` of namespace 0 (the standard's nodes)."""
    return ua.NodeId(ua.Int32(number))


def status_code(code: int) -> ua.StatusCode:
    """Return the StatusCode of ``code`` (a ``ua.StatusCodes`` value)."""
    return ua.StatusCode(ua.UInt32(code))


@dataclass(frozen=True)
class Machinery:
    """A robot's OPC 40001-1 state and operation mode, by the specification's names."""

    item_state: str
    operation_mode: str


def machinery_of(status: RobotStatus | None) -> Machinery:
    """Return the Machinery state and mode of ``status`` (None: not readable)."""
    if status is None:
        return Machinery("NotAvailable", "None")
    if status.state in (RobotState.CHECKING, RobotState.CALIBRATING):
        return Machinery("Executing", "Maintenance")
    if status.job is not None:
        return Machinery("Executing", "Processing")
    return Machinery("NotExecuting", "None")


def values_of(status: RobotStatus, threshold_m: float) -> dict[str, ua.DataValue]:
    """Return the robot variables' values for ``status`` (see :data:`VARIABLES`).

    ``threshold_m``: the robot's policy threshold [m], shown before any estimate too.
    """
    acc = status.accuracy
    t = acc.t if acc is not None else None
    out = {
        "CalibrationState": _value(status.state.value, V.String, t),
        "ThresholdMm": _value(threshold_m * 1e3, V.Double, t),
        "ActiveVersion": _value(status.active.version, V.Int32, t),
        "ActiveVersionHash": _value(status.active.hash, V.String, t),
        "ActiveOffsetsRad": _value([float(v) for v in status.active.offsets], V.Double, t),
        "Alerts": _value([f"{a.kind}: {a.reason}" for a in status.alerts], V.String, t),
    }
    if acc is None:
        waiting = status_code(ua.StatusCodes.BadWaitingForInitialData)
        return out | {n: ua.DataValue(ua.Variant(None), StatusCode=waiting) for n in ACCURACY}
    seconds = acc.seconds_to_crossing
    return out | {
        "EstimatedErrorMm": _value(acc.tcp_error_m * 1e3, V.Double, t),
        "ErrorStdMm": _value(acc.tcp_error_std_m * 1e3, V.Double, t),
        "ErrorUpperBoundMm": _value(acc.upper_bound_m * 1e3, V.Double, t),
        "ProbabilityOverThreshold": _value(acc.probability_over_threshold, V.Double, t),
        "SecondsToPredictedCrossing": _value(
            NO_CROSSING if seconds is None else seconds, V.Double, t
        ),
    }


def axis_values(status: RobotStatus) -> dict[str, ua.DataValue]:
    """Return the axes' ParameterSet values for ``status`` (see :data:`AXIS_PARAMETERS`)."""
    acc, std = status.accuracy, status.active.std
    t = acc.t if acc is not None else None
    out = {}
    for j in range(AXES):
        axis = f"Axis{j + 1}"
        out[f"{axis}.ZeroOffsetRad"] = _value(float(status.active.offsets[j]), V.Double, t)
        sigma = None if std is None else float(std[j])
        out[f"{axis}.ZeroOffsetStdRad"] = (
            _value(sigma, V.Double, t)
            if sigma is not None and math.isfinite(sigma)
            else _bad(ua.StatusCodes.BadNoData)
        )
        if acc is None:
            waiting = ("Monitored", "EstimatedOffsetErrorRad", "EstimatedOffsetErrorStdRad")
            out |= {f"{axis}.{n}": _bad(ua.StatusCodes.BadWaitingForInitialData) for n in waiting}
            continue
        out[f"{axis}.Monitored"] = _value(bool(acc.monitored[j]), V.Boolean, t)
        for name, values in (
            ("EstimatedOffsetErrorRad", acc.offset_error_rad),
            ("EstimatedOffsetErrorStdRad", acc.offset_error_std_rad),
        ):
            value = values[j] if j < len(values) else None
            out[f"{axis}.{name}"] = (
                _bad(ua.StatusCodes.BadNoData) if value is None else _value(value, V.Double, t)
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


def _value(value: object, kind: ua.VariantType, t: datetime | None) -> ua.DataValue:
    return ua.DataValue(ua.Variant(value, kind), SourceTimestamp=cast(ua.DateTime | None, t))


@dataclass(frozen=True)
class StateMachineType:
    """A state machine type we declared: its node and its states' nodes by name."""

    node: Node
    states: dict[str, ua.NodeId]
    numbers: dict[str, int]


@dataclass(frozen=True)
class Types:
    """The types of namespace ``urn:zerocal``."""

    index: int
    robot: Node
    item_state: StateMachineType
    operation_mode: StateMachineType
    machines: Node  # the Objects/Machines folder
    motion_device: Node
    axis: Node


async def declare_types(server: Server) -> Types:
    """Register ``urn:zerocal`` and declare its types and the Machines folder in ``server``."""
    idx = await server.register_namespace(NAMESPACE)
    fsm = server.get_node(numeric_id(ua.ObjectIds.FiniteStateMachineType))
    item_state = await _state_machine_type(
        fsm, idx, "MachineryItemState_StateMachineType", ITEM_STATES
    )
    operation_mode = await _state_machine_type(
        fsm, idx, "MachineryOperationModeStateMachineType", OPERATION_MODES
    )
    base = server.get_node(numeric_id(ua.ObjectIds.BaseObjectType))
    robot = await base.add_object_type(
        string_id("ZerocalRobotType", idx), f"{idx}:ZerocalRobotType"
    )
    for name, kind, array, description in VARIABLES:
        default = [] if array else ua.get_default_value(kind)
        var = await robot.add_variable(
            string_id(f"ZerocalRobotType.{name}", idx), f"{idx}:{name}", default, varianttype=kind
        )
        await var.write_attribute(
            ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(description)))
        )
        if array:
            await var.write_value_rank(ua.ValueRank.OneDimension)
        await var.set_modelling_rule(True)
    for name, inputs, outputs in METHODS:
        method = await robot.add_method(
            string_id(f"ZerocalRobotType.{name}", idx),
            f"{idx}:{name}",
            None,  # the type's declaration: each robot's copy is linked to its handler
            [_argument(*a) for a in inputs],
            [_argument(*a) for a in outputs],
        )
        await method.set_modelling_rule(True)
    identification = await robot.add_object(
        string_id("ZerocalRobotType.Identification", idx), f"{idx}:Identification"
    )
    uri = await identification.add_property(
        string_id("ZerocalRobotType.Identification.ProductInstanceUri", idx),
        f"{idx}:ProductInstanceUri",
        "",
        varianttype=V.String,
    )
    blocks = await robot.add_folder(
        string_id("ZerocalRobotType.MachineryBuildingBlocks", idx), f"{idx}:MachineryBuildingBlocks"
    )
    for name, machine in (
        ("MachineryItemState", item_state),
        ("MachineryOperationMode", operation_mode),
    ):
        declared = await blocks.add_object(
            string_id(f"ZerocalRobotType.MachineryBuildingBlocks.{name}", idx),
            f"{idx}:{name}",
            objecttype=machine.node.nodeid,
            instantiate_optional=False,
        )
        # OPC 40001-1 makes CurrentState's Number mandatory (optional in Part 5).
        current = await declared.get_child("0:CurrentState")
        await current.add_property(
            string_id(f"ZerocalRobotType.MachineryBuildingBlocks.{name}.CurrentState.Number", idx),
            ua.QualifiedName("Number", 0),
            0,
            varianttype=V.UInt32,
        )
        await _mandatory(declared)
    for node in (identification, uri, blocks):
        await node.set_modelling_rule(True)
    folder = await server.nodes.objects.add_folder(string_id("Machines", idx), f"{idx}:Machines")
    motion_device, axis = await _robotics_types(base, idx)
    return Types(idx, robot, item_state, operation_mode, folder, motion_device, axis)


async def _robotics_types(base: Node, idx: int) -> tuple[Node, Node]:
    """Declare MotionDeviceType and AxisType, shaped after OPC 40010-1 (see the docstring)."""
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
    return device, axis


def _argument(name: str, kind: ua.VariantType, description: str) -> ua.Argument:
    return ua.Argument(
        Name=name,
        DataType=numeric_id(kind.value),
        ValueRank=ua.ValueRank.Scalar,
        Description=ua.LocalizedText(description),
    )


async def _state_machine_type(
    fsm: Node, idx: int, name: str, numbers: dict[str, int]
) -> StateMachineType:
    """Declare a FiniteStateMachineType subtype with states ``numbers`` (name: StateNumber)."""
    node = await fsm.add_object_type(string_id(name, idx), f"{idx}:{name}")
    states = {}
    for state, number in numbers.items():
        obj = await node.add_object(
            string_id(f"{name}.{state}", idx), f"{idx}:{state}", objecttype=ua.ObjectIds.StateType
        )
        await (await obj.get_child("0:StateNumber")).write_value(ua.Variant(number, V.UInt32))
        states[state] = obj.nodeid
    return StateMachineType(node, states, dict(numbers))


async def _mandatory(node: Node) -> None:
    """Mark ``node``'s descendants mandatory, so that instantiating its parent type copies them.

    asyncua copies a declaration's children without their modelling rules.
    """
    for child in await node.get_children(refs=ua.ObjectIds.HierarchicalReferences):
        await child.set_modelling_rule(True)
        await _mandatory(child)
    await node.set_modelling_rule(True)


@dataclass(frozen=True)
class RobotNodes:
    """The nodes of one robot object: the object, its methods, the variables to write."""

    name: str
    object: Node
    force_calibration: Node
    report_event: Node
    variables: dict[str, ua.NodeId]  # VARIABLES' names, the state machines' CurrentState ...


async def add_robot(server: Server, types: Types, name: str) -> RobotNodes:
    """Add robot ``name``'s object (an instance of ZerocalRobotType) under Machines."""
    idx = types.index
    robot = await types.machines.add_object(
        string_id(f"robot:{name}", idx), ua.QualifiedName(name, idx), objecttype=types.robot.nodeid
    )
    variables = {n: (await robot.get_child(f"{idx}:{n}")).nodeid for n, *_ in VARIABLES}
    uri = await robot.get_child([f"{idx}:Identification", f"{idx}:ProductInstanceUri"])
    await uri.write_value(ua.Variant(f"{NAMESPACE}:robot:{name}", V.String))
    for machine in ("MachineryItemState", "MachineryOperationMode"):
        current = await robot.get_child(
            [f"{idx}:MachineryBuildingBlocks", f"{idx}:{machine}", "0:CurrentState"]
        )
        variables[f"{machine}.CurrentState"] = current.nodeid
        variables[f"{machine}.CurrentState.Id"] = (await current.get_child("0:Id")).nodeid
        variables[f"{machine}.CurrentState.Number"] = (await current.get_child("0:Number")).nodeid
    variables |= await _add_manipulator(types, robot, name)
    return RobotNodes(
        name=name,
        object=robot,
        force_calibration=await robot.get_child(f"{idx}:ForceCalibration"),
        report_event=await robot.get_child(f"{idx}:ReportEvent"),
        variables=variables,
    )


async def _add_manipulator(types: Types, robot: Node, name: str) -> dict[str, ua.NodeId]:
    """Add ``MotionDevices/Manipulator`` with its six axes to ``robot``; return their variables."""
    idx = types.index
    devices = await robot.add_folder(
        string_id(f"robot:{name}.MotionDevices", idx), f"{idx}:MotionDevices"
    )
    arm = await devices.add_object(
        string_id(f"robot:{name}.Manipulator", idx),
        f"{idx}:Manipulator",
        objecttype=types.motion_device.nodeid,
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


def machinery_values(types: Types, machinery: Machinery) -> dict[str, ua.DataValue]:
    """Return the state machines' CurrentState values for ``machinery``."""
    out: dict[str, ua.DataValue] = {}
    for machine, sm_type, state in (
        ("MachineryItemState", types.item_state, machinery.item_state),
        ("MachineryOperationMode", types.operation_mode, machinery.operation_mode),
    ):
        out |= {
            f"{machine}.CurrentState": ua.DataValue(
                ua.Variant(ua.LocalizedText(state, "en"), V.LocalizedText)
            ),
            f"{machine}.CurrentState.Id": ua.DataValue(ua.Variant(sm_type.states[state], V.NodeId)),
            f"{machine}.CurrentState.Number": ua.DataValue(
                ua.Variant(sm_type.numbers[state], V.UInt32)
            ),
        }
    return out
