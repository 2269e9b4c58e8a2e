"""Reading a UR controller's calibrated kinematics from its primary interface.

A small primary-interface server on loopback (a thread: the client is plain
sockets, no GIL-holding library) sends messages in the documented format: a
text message first, then a robot-state message with a joint-data package and
the kinematics package. It stands in for the controller, which is not here.
"""

from __future__ import annotations

import contextlib
import json
import socket
import struct
import threading
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from calibration.errors import RobotConnectionLost, RobotError
from calibration.models.kinematics import tcp_positions
from service.cli.main import run
from service.drivers.ur_primary import read_controller_kinematics

# ur-rtde's ports are fixed (RTDE 30004): make test runs these after the others, serially.
pytestmark = pytest.mark.ur_ports

# A calibrated UR10e as a controller reports it: small a/alpha corrections and
# large, mutually cancelling d and theta corrections on the parallel axes.
THETA = np.array([-2.4e-07, 1.6023395, -1.6860719, 0.0837331, -1.0e-07, 3.9e-08])
A = np.array([2.1e-05, 0.0193171, -0.5692517, -4.6e-05, -6.4e-05, 0.0])
D = np.array([0.1805398, 439.1409741, -446.0270598, 7.0603369, 0.1198113, 0.1156709])
ALPHA = np.array([1.5701461, 0.0013942, 0.0069382, 1.5699847, -1.5703852, 0.0])


def _package(kind: int, payload: bytes) -> bytes:
    return struct.pack(">iB", 5 + len(payload), kind) + payload


def _message(kind: int, payload: bytes) -> bytes:
    return struct.pack(">iB", 5 + len(payload), kind) + payload


def _kinematics_payload() -> bytes:
    return struct.pack(">6I24dI", *range(1, 7), *THETA, *A, *D, *ALPHA, 1)


def _serve(messages: list[bytes], *, hold: bool = True) -> tuple[int, threading.Thread]:
    """Serve ``messages`` to one client; then hold the link open, or close it."""
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]

    def handle() -> None:
        with listener:
            conn, _ = listener.accept()
            with conn:
                for message in messages:
                    conn.sendall(message)
                if hold:
                    # Until the client hangs up; one that refuses the stream resets it.
                    with contextlib.suppress(ConnectionResetError):
                        conn.recv(1)

    thread = threading.Thread(target=handle, daemon=True)
    thread.start()
    return port, thread


def _dh_flange(q: np.ndarray) -> np.ndarray:
    """Standard DH with theta offsets, by hand: prod Rz(q + theta) Tz(d) Tx(a) Rx(alpha)."""
    out = []
    for row in q:
        pose = np.eye(4)
        for i in range(6):
            c, s = np.cos(row[i] + THETA[i]), np.sin(row[i] + THETA[i])
            ca, sa = np.cos(ALPHA[i]), np.sin(ALPHA[i])
            pose = pose @ np.array(
                [
                    [c, -s * ca, s * sa, A[i] * c],
                    [s, c * ca, -c * sa, A[i] * s],
                    [0, sa, ca, D[i]],
                    [0, 0, 0, 1],
                ]
            )
        out.append(pose[:3, 3])
    return np.array(out)


def test_kinematics_are_read_past_other_messages_and_packages():
    state = _package(1, b"\x00" * 41 * 6) + _package(5, _kinematics_payload())
    text = _message(20, b"\x03" + b"version 5.11")
    port, thread = _serve([text, _message(16, state)])
    kin = read_controller_kinematics("127.0.0.1", port, timeout=5.0)
    thread.join(timeout=5)
    np.testing.assert_array_equal(kin.theta, THETA)
    np.testing.assert_array_equal(kin.d, D)
    assert kin.checksums == (1, 2, 3, 4, 5, 6) and kin.calibration_status == 1
    model = kin.model("ur10e")
    q = np.random.default_rng(0).uniform(-3, 3, (20, 6))
    np.testing.assert_allclose(tcp_positions(model, q, np.zeros(3)), _dh_flange(q), atol=1e-9)


def test_ur_model_writes_a_urdf_that_reloads_to_the_controller_kinematics(tmp_path, capsys):
    port, thread = _serve([_message(16, _package(5, _kinematics_payload()))])
    out = tmp_path / "controller.urdf"
    assert (
        run(["ur-model", "127.0.0.1", "--port", str(port), "--family", "ur10e", "-o", str(out)])
        == 0
    )
    thread.join(timeout=5)
    printed = capsys.readouterr().out
    assert "calibration status 1" in printed and "flange differs from the nominal" in printed
    pm = pin.buildModelFromUrdf(str(out))
    data = pm.createData()
    fid = pm.getFrameId("tool0")
    q = np.random.default_rng(1).uniform(-3, 3, (5, 6))
    for row, expected in zip(q, _dh_flange(q), strict=True):
        pin.framesForwardKinematics(pm, data, row)
        np.testing.assert_allclose(data.oMf[fid].translation, expected, atol=1e-8)


def test_a_cut_off_package_is_a_clear_error():
    payload = _kinematics_payload()[:100]
    port, thread = _serve([_message(16, _package(5, payload))])
    with pytest.raises(RobotError, match="KINEMATICS_INFO package of 100 bytes"):
        read_controller_kinematics("127.0.0.1", port, timeout=5.0)
    thread.join(timeout=5)


def test_a_stream_that_is_not_the_primary_interface_is_refused():
    port, thread = _serve([b"HTTP/1.1 200 OK\r\n\r\n"])
    with pytest.raises(RobotError, match="not a UR primary interface"):
        read_controller_kinematics("127.0.0.1", port, timeout=5.0)
    thread.join(timeout=5)


def test_a_controller_that_closes_or_is_absent_is_a_lost_connection(tmp_path):
    port, thread = _serve([_message(16, _package(1, b"\x00" * 10))[:8]], hold=False)
    with pytest.raises(RobotConnectionLost, match="closed the primary interface"):
        read_controller_kinematics("127.0.0.1", port, timeout=5.0)
    thread.join(timeout=5)
    free = socket.create_server(("127.0.0.1", 0))
    unused = free.getsockname()[1]
    free.close()
    with pytest.raises(RobotConnectionLost, match=f"127.0.0.1:{unused}"):
        read_controller_kinematics("127.0.0.1", unused, timeout=1.0)
    assert not Path(tmp_path / "never.urdf").exists()


def _trickle(stop: threading.Event) -> tuple[int, threading.Thread]:
    """A server that announces a 1000-byte message, then sends one byte every 0.5 s.

    It gives up after 20 bytes (10 s) and closes: a reader without an overall
    deadline then reports a closed link instead of the deadline, and fails.
    """
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]

    def handle() -> None:
        with listener:
            conn, _ = listener.accept()
            with conn:
                conn.sendall(struct.pack(">iB", 1000, 16))
                for _ in range(20):
                    if stop.wait(0.5):
                        return
                    try:
                        conn.sendall(b"\x00")
                    except OSError:  # the client gave up and closed: done
                        return

    thread = threading.Thread(target=handle, daemon=True)
    thread.start()
    return port, thread


def test_a_server_that_trickles_bytes_hits_the_overall_deadline(tmp_path, capsys):
    stop = threading.Event()
    port, thread = _trickle(stop)
    out = tmp_path / "controller.urdf"
    try:
        argv = ["ur-model", "127.0.0.1", "--port", str(port), "--family", "ur10e"]
        code = run([*argv, "--timeout", "1.5", "-o", str(out)])
    finally:
        stop.set()
        thread.join(timeout=5)
    assert code == 7
    err = capsys.readouterr().err
    assert f"127.0.0.1:{port} sent no kinematics within 1.5 s" in err
    assert not out.exists()


def _kinematics(theta, a, d, alpha) -> bytes:
    payload = struct.pack(">6I24dI", *range(1, 7), *theta, *a, *d, *alpha, 1)
    return _message(16, _package(5, payload))


@pytest.mark.parametrize(
    ("case", "message", "family"),
    [
        ("all zeros", _kinematics(*np.zeros((4, 6))), "ur10e"),
        ("1e300 link lengths", _kinematics(THETA, np.full(6, 1e300), D, ALPHA), "ur10e"),
        ("a UR10e read as a UR5", _kinematics(THETA, A, D, ALPHA), "ur5"),
        ("a metre off", _kinematics(THETA, A, D + np.array([1.0, 0, 0, 0, 0, 0]), ALPHA), "ur10e"),
    ],
)
def test_implausible_kinematics_are_refused_and_no_urdf_is_written(
    tmp_path, capsys, case, message, family
):
    port, thread = _serve([message])
    out = tmp_path / "controller.urdf"
    argv = ["ur-model", "127.0.0.1", "--port", str(port), "--family", family, "-o", str(out)]
    assert run(argv) == 7, case
    thread.join(timeout=5)
    err = capsys.readouterr().err
    assert "reports kinematics whose flange is" in err and f"from the nominal {family}" in err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_the_calibrated_controller_kinematics_pass_the_plausibility_check(tmp_path, capsys):
    port, thread = _serve([_message(16, _package(5, _kinematics_payload()))])
    out = tmp_path / "controller.urdf"
    argv = ["ur-model", "127.0.0.1", "--port", str(port), "--family", "ur10e", "-o", str(out)]
    assert run([*argv, "--json"]) == 0
    thread.join(timeout=5)
    doc = json.loads(capsys.readouterr().out)
    assert doc["output"] == str(out) and doc["family"] == "ur10e"
    assert doc["d"] == D.tolist() and doc["calibration_status"] == 1
    assert 0 < doc["deviation_m"] < 0.02
    assert out.is_file()
