"""The UR driver: ur-rtde's real receive path over loopback RTDE, the control path on a stand-in.

No arm is here: the RTDE stream comes from the emulated controller process
(``sim.ur_controller``), the control interface is the recording
stand-in of ``ur_loopback``.
"""

from __future__ import annotations

import socket
import struct
import sys
import threading
import time

import numpy as np
import pytest

from calibration.design.sampler import sample_contact_poses
from calibration.errors import ProtectiveStop, RobotConnectionLost, RobotError
from calibration.io.setup import load_setup
from calibration.probing.robot import ControllerState
from service.drivers.errors import DriverUnavailable
from service.drivers.ur import RECEIVE_VARIABLES, UrRobot
from sim import rtde_protocol
from sim.rtde_protocol import RtdeProtocolServer, message
from tests.support.cells import EXAMPLE, OFFSETS, setup_from_text
from tests.support.ur_loopback import StandInControl, StandInDashboard, emulated_ur
from tests.support.ur_rtde_required import require_rtde_receive

# ur-rtde's ports are fixed (RTDE 30004): make test runs these after the others, serially.
pytestmark = pytest.mark.ur_ports

rtde_receive = require_rtde_receive()

HOME = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]


@pytest.fixture(scope="module")
def cell():
    return load_setup(EXAMPLE)


@pytest.fixture
def ur():
    """A fresh emulated controller, ur-rtde's receive interface on it, stand-in control."""
    with emulated_ur(EXAMPLE, OFFSETS) as server:
        receive = rtde_receive.RTDEReceiveInterface("127.0.0.1", 500.0, RECEIVE_VARIABLES)
        control = StandInControl(server.command_port)
        robot = UrRobot(
            "127.0.0.1", receive=receive, control=control, dashboard=StandInDashboard(control)
        )
        yield robot, control
        receive.disconnect()
        control.disconnect()


def test_without_ur_rtde_the_driver_says_what_to_install(monkeypatch):
    for name in ("rtde_receive", "rtde_control", "dashboard_client"):
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(DriverUnavailable, match=r"zerocal\[ur\]"):
        UrRobot("127.0.0.1")


def test_nothing_listening_is_a_connection_error():
    with pytest.raises(RobotConnectionLost, match="cannot connect"):
        UrRobot("127.0.0.1")


def _read_message(sock: socket.socket) -> tuple[str, bytes]:
    head = sock.recv(3, socket.MSG_WAITALL)
    size, kind = struct.unpack(">HB", head)
    return chr(kind), sock.recv(size - 3, socket.MSG_WAITALL) if size > 3 else b""


def test_protocol_handshake_and_data_by_hand():
    # The RTDE guide's sequence with a plain socket: version, controller
    # version, output recipe with ur-rtde's trailing comma, start, data.
    server = RtdeProtocolServer(port=0)
    stop = threading.Event()

    def serve() -> None:
        t = 0.0
        while not stop.is_set():
            server.poll(0.001)
            t += 0.002
            server.publish({"timestamp": t, "actual_q": [0.5] * 6, "safety_mode": 1})

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        with socket.create_connection(("127.0.0.1", server.port), timeout=5) as sock:
            sock.sendall(message("V", struct.pack(">H", 2)))
            assert _read_message(sock) == ("V", b"\x01")
            sock.sendall(message("v"))
            kind, payload = _read_message(sock)
            assert kind == "v" and struct.unpack(">4I", payload)[0] >= 5
            sock.sendall(
                message("O", struct.pack(">d", 500.0) + b"timestamp,actual_q,safety_mode,")
            )
            kind, payload = _read_message(sock)
            assert kind == "O" and payload[0] == 1
            assert payload[1:].decode() == "DOUBLE,VECTOR6D,INT32"  # the empty name ignored
            sock.sendall(message("O", struct.pack(">d", 500.0) + b"no_such_thing,"))
            assert _read_message(sock) == ("O", b"\x00NOT_FOUND")
            sock.sendall(message("S"))
            assert _read_message(sock) == ("S", b"\x01")
            kind, payload = _read_message(sock)
            while kind != "U":
                kind, payload = _read_message(sock)
            recipe, t, *rest = struct.unpack(">Bd6di", payload)
            assert recipe == 1 and t > 0 and rest[:6] == [0.5] * 6 and rest[6] == 1
    finally:
        stop.set()
        thread.join()
        server.close()


def test_ur_rtde_default_recipe_is_served_in_full():
    # Without a variable list ur-rtde asks for some 60 outputs: all are known.
    names = rtde_protocol.names_of(b"timestamp,actual_q,")
    assert names == ["timestamp", "actual_q"]
    default = [
        "target_qdd",
        "joint_temperatures",
        "payload_cog",
        "output_int_register_12",
        "output_double_register_19",
        "actual_tool_accelerometer",
        "ft_raw_wrench",
    ]
    assert all(n in rtde_protocol.OUTPUT_TYPES for n in default)


def test_the_receive_path_reads_the_emulated_arm(ur):
    # What the Robot protocol asks of it is driven by probing in
    # test_robot_contract.py (every scenario on both robots); here the reads.
    robot, _ = ur
    assert robot.state() is ControllerState.READY
    assert np.allclose(robot.read_joints(), HOME, atol=1e-9)
    t0 = robot.time()
    robot.tare()
    assert robot.time() > t0
    assert np.linalg.norm(robot.read_wrench()) < 1e-3


def test_moves_go_through_the_control_interface(ur, cell):
    robot, control = ur
    target = np.add(HOME, [0.2, 0.0, 0.0, 0.0, 0.0, 0.1])
    robot.move_joints(target, speed=1.5, acceleration=2.5)
    assert control.commands[-1] == ("moveJ", (target.tolist(), 1.5, 2.5, False))
    assert np.allclose(robot.read_joints(), target, atol=1e-6)
    before = robot.read_joints()
    robot.retract(np.array([0.0, 0.0, 0.02]), speed=0.1)
    name, (_, speed, _, asynchronous) = control.commands[-1]
    assert name == "moveL" and speed == 0.1 and not asynchronous
    moved = np.array(
        control.send(
            "forward_kinematics",
            q=robot.read_joints().tolist(),
            tcp_offset=[*cell.probe.tcp_in_flange, 0, 0, 0],
        )["pose"]
    )
    start = np.array(
        control.send(
            "forward_kinematics", q=before.tolist(), tcp_offset=[*cell.probe.tcp_in_flange, 0, 0, 0]
        )["pose"]
    )
    assert np.allclose(moved[:3] - start[:3], [0.0, 0.0, 0.02], atol=1e-5)


def test_a_refused_or_failing_command_is_an_error_not_a_silence(ur):
    robot, control = ur
    control.fail["moveJ"] = "false"
    with pytest.raises(RobotError, match="refused moveJ"):
        robot.move_joints(np.array(HOME), speed=1.0, acceleration=1.0)
    control.fail["zeroFtSensor"] = "raise"
    with pytest.raises(RobotConnectionLost, match="zeroFtSensor"):
        robot.tare()


def test_guarded_approach_stops_at_the_surface(ur, cell):
    robot, control = ur
    plan = sample_contact_poses(cell, 1, np.random.default_rng(11))
    from tests.support.cells import go_above, true_height

    go_above(robot, cell, plan.q[0], plan.approach[0], 0.004)
    robot.tare()
    reading = robot.approach(plan.approach[0], speed=0.002, force_threshold=5.0, max_travel=0.012)
    assert reading.contacted and 5.0 < reading.max_force < 20.0
    assert [c[0] for c in control.commands[-3:]] == ["zeroFtSensor", "moveL", "stopL"]
    assert control.commands[-2][1][3] is True  # the approach's moveL is asynchronous
    true_tcp = np.array(control.send("true_tcp", q=[reading.q_read.tolist()])["tcp"])
    assert abs(true_height(cell, true_tcp)[0]) < 20e-6


def test_protective_stop_during_an_approach_and_its_unlock(ur, cell):
    robot, control = ur
    control.send("inject", fault="ProtectiveStopFault", args={"after_travel": 0.001})
    robot.move_joints(np.add(HOME, [0.3, 0, 0, 0, 0, 0]), speed=1.5, acceleration=2.5)
    robot.tare()
    with pytest.raises(ProtectiveStop):
        robot.approach(np.array([0.0, 0.0, -1.0]), speed=0.01, force_threshold=5.0, max_travel=0.01)
    assert robot.state() is ControllerState.PROTECTIVE_STOP
    with pytest.raises(ProtectiveStop, match="unlock"):
        robot.move_joints(np.array(HOME), speed=1.0, acceleration=1.0)
    robot.unlock_protective_stop()
    assert robot.state() is ControllerState.READY
    assert ("reuploadScript", ()) in control.commands


def test_a_dropped_link_is_reported_and_reconnect_restores_it(ur):
    robot, control = ur
    control.send("drop")
    deadline = time.monotonic() + 5.0
    with pytest.raises(RobotConnectionLost):
        while time.monotonic() < deadline:  # ur-rtde notices within some 30 ms
            robot.read_joints()
    assert robot.state() is ControllerState.DISCONNECTED
    robot.reconnect()
    assert robot.state() is ControllerState.READY
    assert np.allclose(robot.read_joints(), HOME, atol=1e-9)


def test_the_setup_is_the_controllers_model(ur, cell):
    robot, _ = ur
    q = np.random.default_rng(8).uniform(-3, 3, (5, 6))
    assert robot.model_deviation(cell, q) < 1e-12
    other = setup_from_text(
        '[robot]\nmodel = "ur5e"\n[probe]\ntcp = [0.03, 0.0, 0.10]\nradius = 0.01\n'
        '[[planes]]\nname = "p"\npoint = [0.0, -0.45, 0.1]\nnormal = [0.0, 0.0, 1.0]\n'
    )
    assert robot.model_deviation(other, q) > 1e-2
