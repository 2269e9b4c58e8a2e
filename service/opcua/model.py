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

The robots' ``MotionDevices`` (OPC 40010-1's shape) are in
:mod:`service.opcua.robotics`.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import cast

from asyncua import Node, Server, ua

from service.runs.status import RobotActivity, RobotStatus

NAMESPACE = "urn:zerocal"
# OPC 40001-1's state numbers (MachineryItemState_StateMachineType,
# MachineryOperationModeStateMachineType).
ITEM_STATES = {"NotAvailable": 0, "OutOfService": 1, "NotExecuting": 2, "Executing": 3}
OPERATION_MODES = {"None": 0, "Maintenance": 1, "Setup": 2, "Processing": 3}
NO_CROSSING = -1.0  # SecondsToPredictedCrossing when none is predicted within the horizon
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
    if status.state in (RobotActivity.CHECKING, RobotActivity.CALIBRATING):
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
        "CalibrationState": data_value(status.state.value, V.String, t),
        "ThresholdMm": data_value(threshold_m * 1e3, V.Double, t),
        "ActiveVersion": data_value(status.active.version, V.Int32, t),
        "ActiveVersionHash": data_value(status.active.hash, V.String, t),
        "ActiveOffsetsRad": data_value([float(v) for v in status.active.offsets], V.Double, t),
        "Alerts": data_value([f"{a.kind}: {a.reason}" for a in status.alerts], V.String, t),
    }
    if acc is None:
        waiting = status_code(ua.StatusCodes.BadWaitingForInitialData)
        return out | {n: ua.DataValue(ua.Variant(None), StatusCode=waiting) for n in ACCURACY}
    seconds = acc.seconds_to_crossing
    return out | {
        "EstimatedErrorMm": data_value(acc.tcp_error_m * 1e3, V.Double, t),
        "ErrorStdMm": data_value(acc.tcp_error_std_m * 1e3, V.Double, t),
        "ErrorUpperBoundMm": data_value(acc.upper_bound_m * 1e3, V.Double, t),
        "ProbabilityOverThreshold": data_value(acc.probability_over_threshold, V.Double, t),
        "SecondsToPredictedCrossing": data_value(
            NO_CROSSING if seconds is None else seconds, V.Double, t
        ),
    }


def data_value(value: object, kind: ua.VariantType, t: datetime | None) -> ua.DataValue:
    """Return ``value`` as a ``kind`` DataValue with ``t`` as its source timestamp."""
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
    return Types(idx, robot, item_state, operation_mode, folder)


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
    return RobotNodes(
        name=name,
        object=robot,
        force_calibration=await robot.get_child(f"{idx}:ForceCalibration"),
        report_event=await robot.get_child(f"{idx}:ReportEvent"),
        variables=variables,
    )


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
