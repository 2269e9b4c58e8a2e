"""A UR controller's own calibrated kinematics, read from its primary interface.

Every UR controller (software 3.6 and later) sends a ``KINEMATICS_INFO``
package in its robot-state messages on the primary client interface (port
30001): the DH parameters with the factory calibration (``calibration.conf``)
applied. That is what the controller's joint readings mean, so it is the
nominal model zerocal identifies its offsets on top of (ECOSYSTEM.md: the
calibration's theta corrections are not joint offsets). Plain sockets and
``struct``: nothing to install.

Wire format (big-endian): a message is ``int32 size`` (including itself),
``uint8 type``; a robot-state message (type 16) holds packages, each
``int32 size``, ``uint8 type``; ``KINEMATICS_INFO`` (type 5) is 6 ``uint32``
checksums, then 6 doubles each of DH theta, a, d, alpha, then ``uint32``
calibration status.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from dataclasses import dataclass

import numpy as np

from calibration.design.advise import workspace_configurations
from calibration.errors import InputError, RobotConnectionLost, RobotError
from calibration.models.kinematics import tcp_positions
from calibration.models.robots import BUILTIN_MODELS, DHTable, RobotModel, dh_model, from_dh
from service.drivers.errors import ImplausibleKinematics
from service.drivers.ur_primary_defaults import DEFAULT_TIMEOUT_S, PRIMARY_PORT

MESSAGE_ROBOT_STATE = 16
PACKAGE_KINEMATICS_INFO = 5
_HEADER = struct.Struct(">iB")
_KINEMATICS = struct.Struct(">6I24dI")
MAX_MESSAGE_BYTES = 1 << 16  # a robot-state message is a few kB: more is a broken stream
# A factory calibration corrects manufacturing tolerances: the flange moves by
# millimetres. 20 mm over the workspace is far beyond that and below the
# smallest gap between two families' nominal models (UR3 and UR3e: 29 mm), so
# a wrong --family, an all-zero table or overflowing values are all refused.
MAX_DEVIATION_M = 0.02
DEVIATION_POSES = 200


@dataclass(frozen=True, eq=False)
class ControllerKinematics:
    """The controller's DH parameters [m, rad], shape (6,) each, and its calibration tags."""

    theta: np.ndarray
    a: np.ndarray
    d: np.ndarray
    alpha: np.ndarray
    checksums: tuple[int, ...]
    calibration_status: int

    def model(self, family: str) -> RobotModel:
        """Return the robot model of these kinematics, with ``family``'s limits and names."""
        if family not in BUILTIN_MODELS:
            raise InputError(
                "--family", f"unknown UR family {family!r}; known: {', '.join(BUILTIN_MODELS)}"
            )
        nominal = dh_model(family)
        table = DHTable(d=self.d, a=self.a, alpha=self.alpha, theta=self.theta)
        return from_dh(
            f"{family}_controller", table, nominal.lower, nominal.upper, nominal.joint_names
        )


def parse_kinematics(package: bytes) -> ControllerKinematics:
    """Return the kinematics in a ``KINEMATICS_INFO`` package body (after its header)."""
    if len(package) < _KINEMATICS.size:
        raise RobotError(
            f"KINEMATICS_INFO package of {len(package)} bytes, expected {_KINEMATICS.size}"
        )
    values = _KINEMATICS.unpack_from(package)
    doubles = np.array(values[6:30]).reshape(4, 6)
    if not np.all(np.isfinite(doubles)):
        raise RobotError("KINEMATICS_INFO holds NaN or infinite DH parameters")
    return ControllerKinematics(
        theta=doubles[0],
        a=doubles[1],
        d=doubles[2],
        alpha=doubles[3],
        checksums=tuple(values[:6]),
        calibration_status=int(values[30]),
    )


def kinematics_in_message(body: bytes) -> ControllerKinematics | None:
    """Return the kinematics in a robot-state message body (after its header), if present."""
    offset = 0
    while offset + _HEADER.size <= len(body):
        size, kind = _HEADER.unpack_from(body, offset)
        if size < _HEADER.size or offset + size > len(body):
            raise RobotError(f"robot-state package of size {size} at byte {offset} is cut off")
        if kind == PACKAGE_KINEMATICS_INFO:
            return parse_kinematics(body[offset + _HEADER.size : offset + size])
        offset += size
    return None


def _receive(sock: socket.socket, count: int, where: str, deadline: float) -> bytes:
    """Return ``count`` bytes, or raise once the overall ``deadline`` (monotonic) has passed.

    The socket timeout is re-armed with what is left before every ``recv``:
    a per-call timeout alone lets a server that trickles a byte at a time
    keep the reader waiting forever.
    """
    chunks, left = [], count
    while left:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TimeoutError
        sock.settimeout(remaining)
        chunk = sock.recv(left)
        if not chunk:
            raise RobotConnectionLost(f"{where} closed the primary interface")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def read_controller_kinematics(
    host: str, port: int = PRIMARY_PORT, timeout: float = DEFAULT_TIMEOUT_S
) -> ControllerKinematics:
    """Return the calibrated kinematics the controller at ``host`` reports.

    ``timeout`` [s] bounds the whole read, connection included.

    Raises
    ------
    RobotConnectionLost
        When the controller cannot be reached, closes the link, or sends no
        kinematics within ``timeout`` seconds.
    RobotError
        When the stream is not the primary interface's format.
    """
    where = f"{host}:{port}"
    deadline = time.monotonic() + timeout
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            while True:
                size, kind = _HEADER.unpack(_receive(sock, _HEADER.size, where, deadline))
                if not _HEADER.size <= size <= MAX_MESSAGE_BYTES:
                    raise RobotError(
                        f"{where} sent a message of size {size}: not a UR primary "
                        "interface, or the stream lost its framing"
                    )
                body = _receive(sock, size - _HEADER.size, where, deadline)
                if kind == MESSAGE_ROBOT_STATE:
                    found = kinematics_in_message(body)
                    if found is not None:
                        return found
    except TimeoutError as exc:
        raise RobotConnectionLost(f"{where} sent no kinematics within {timeout:g} s") from exc
    except OSError as exc:
        raise RobotConnectionLost(f"{where}: {exc.strerror or exc}") from exc


def flange_deviation(kinematics: ControllerKinematics, family: str) -> float:
    """Return the largest flange distance [m] from ``family``'s nominal model over the workspace.

    Infinite when the reported numbers overflow the forward kinematics.
    """
    model = kinematics.model(family)
    q = workspace_configurations(model, DEVIATION_POSES, np.random.default_rng(0))
    with np.errstate(all="ignore"):  # 1e300 link lengths overflow; judged just below
        flange = tcp_positions(model, q, np.zeros(3))
        distance = np.linalg.norm(flange - tcp_positions(dh_model(family), q, np.zeros(3)), axis=1)
    if not np.all(np.isfinite(distance)):
        return math.inf
    return float(np.max(distance))


def check_plausible(kinematics: ControllerKinematics, family: str, source: str) -> float:
    """Return the flange deviation from the nominal ``family``; raise when implausible.

    Raises
    ------
    ImplausibleKinematics
        When the flange is more than :data:`MAX_DEVIATION_M` from the nominal
        anywhere in the workspace (all-zero or overflowing DH tables, another arm).
    """
    deviation = flange_deviation(kinematics, family)
    if not deviation <= MAX_DEVIATION_M:
        raise ImplausibleKinematics(source, family, deviation, MAX_DEVIATION_M)
    return deviation
