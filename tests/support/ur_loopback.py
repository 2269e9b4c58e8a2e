"""Loopback stand-ins for a UR controller: an emulated-controller process and a control client.

No arm is here. The RTDE receive path is real: ur-rtde's ``RTDEReceiveInterface``
reads the stream of ``sim.ur_controller``, run in its own process
(ur-rtde's constructor blocks holding the GIL). The control path is a stand-in:
ur-rtde's ``RTDEControlInterface`` needs a controller that runs its URScript,
so :class:`StandInControl` offers the same methods, records every command,
forwards it to the emulated controller, and injects faults on request.
"""

from __future__ import annotations

import contextlib
import json
import socket
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tests.support.paths import ROOT

ROOT = ROOT


@dataclass
class EmulatedUr:
    """A running emulated controller process and its ports."""

    process: subprocess.Popen
    rtde_port: int
    command_port: int


@contextlib.contextmanager
def emulated_ur(
    setup_path: Path, offsets: np.ndarray, *, speedup: float = 8.0, encoder_noise: float = 0.0
) -> Iterator[EmulatedUr]:
    """Run ``sim.ur_controller`` for the cell at ``setup_path`` until the block ends."""
    command = [
        sys.executable,
        "-m",
        "sim.ur_controller",
        str(setup_path),
        "--offsets",
        ",".join(repr(float(v)) for v in offsets),
        "--speedup",
        str(speedup),
        "--encoder-noise",
        str(encoder_noise),
        "--ideal",
    ]
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        line = process.stdout.readline() if process.stdout else ""
        if not line.startswith("READY"):
            raise RuntimeError(f"emulated controller did not start: {line!r}")
        _, rtde_port, command_port = line.split()
        server = EmulatedUr(process, int(rtde_port), int(command_port))
        try:
            yield server
        finally:
            with contextlib.suppress(OSError, RuntimeError):
                closer = StandInControl(server.command_port)
                try:
                    closer.send("shutdown")
                finally:
                    closer.disconnect()
    finally:
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        if process.stdout:
            process.stdout.close()


@dataclass
class StandInControl:
    """Stand-in for ur-rtde's ``RTDEControlInterface`` (no arm here, see the module doc).

    ``commands`` records every call as (name, args). ``fail`` maps a method
    name to what its next call does instead: ``"false"`` (the controller
    refuses, as ur-rtde reports) or ``"raise"`` (ur-rtde's RuntimeError on a
    dropped link).
    """

    port: int
    commands: list[tuple[str, tuple[Any, ...]]] = field(default_factory=list)
    fail: dict[str, str] = field(default_factory=dict)
    _sock: socket.socket | None = None
    _ids: int = 0

    def __post_init__(self) -> None:
        self._connect()

    def _connect(self) -> None:
        self.disconnect()
        self._sock = socket.create_connection(("127.0.0.1", self.port), timeout=30)
        self._file = self._sock.makefile("rb")

    def send(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send one command and return its reply (blocking moves reply when done)."""
        if self._sock is None:
            raise RuntimeError("stand-in control is disconnected")
        self._ids += 1
        try:
            self._sock.sendall(json.dumps({"id": self._ids, "cmd": cmd, **args}).encode() + b"\n")
            line = self._file.readline()
        except OSError as exc:
            raise RuntimeError(f"stand-in control: {exc}") from exc
        if not line:
            self.disconnect()
            raise RuntimeError("stand-in control: the controller closed the connection")
        return json.loads(line)

    def _record(self, name: str, *args: Any) -> bool:
        self.commands.append((name, args))
        what = self.fail.pop(name, None)
        if what == "raise":
            raise RuntimeError(f"injected failure of {name}")
        return what != "false"

    # -- the RTDEControlInterface methods the driver uses --------------------
    def moveJ(self, q, speed=1.05, acceleration=1.4, asynchronous=False) -> bool:
        if not self._record("moveJ", q, speed, acceleration, asynchronous):
            return False
        reply = self.send(
            "moveJ", q=list(q), speed=speed, acceleration=acceleration, asynchronous=asynchronous
        )
        return bool(reply["ok"])

    def moveL(self, pose, speed=0.25, acceleration=1.2, asynchronous=False) -> bool:
        if not self._record("moveL", pose, speed, acceleration, asynchronous):
            return False
        reply = self.send(
            "moveL",
            pose=list(pose),
            speed=speed,
            acceleration=acceleration,
            asynchronous=asynchronous,
        )
        return bool(reply["ok"])

    def stopL(self, a=10.0, asynchronous=False) -> None:
        self._record("stopL", a)
        self.send("stopL")

    def stopJ(self, a=2.0, asynchronous=False) -> None:
        self._record("stopJ", a)
        self.send("stopJ")

    def zeroFtSensor(self) -> bool:
        if not self._record("zeroFtSensor"):
            return False
        return bool(self.send("zeroFtSensor")["ok"])

    def reuploadScript(self) -> bool:
        return self._record("reuploadScript")

    def getForwardKinematics(self, q, tcp_offset) -> list[float]:
        self._record("getForwardKinematics", q, tcp_offset)
        return self.send("forward_kinematics", q=list(q), tcp_offset=list(tcp_offset))["pose"]

    def isConnected(self) -> bool:
        return self._sock is not None

    def reconnect(self) -> bool:
        self._record("reconnect")
        self._connect()
        return True

    def disconnect(self) -> None:
        if self._sock is not None:
            self._file.close()
            self._sock.close()
            self._sock = None


@dataclass
class StandInDashboard:
    """Stand-in for ur-rtde's ``DashboardClient``: unlocks through the command port."""

    control: StandInControl
    unlocked: int = 0

    def connect(self) -> None:
        """Nothing to connect: the stand-in control's link is used."""

    def isConnected(self) -> bool:
        return self.control.isConnected()

    def unlockProtectiveStop(self) -> None:
        self.unlocked += 1
        self.control.send("unlockProtectiveStop")
