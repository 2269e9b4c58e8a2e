"""An emulated UR controller on loopback: RTDE data from the MuJoCo cell, commands over JSON lines.

No arm is here. To test a UR driver (:mod:`service.drivers.ur`) end to end,
this process runs the emulated cell (:class:`sim.emulator.Emulator`) at a fixed multiple
of real time and

* streams its state over RTDE (:mod:`sim.rtde_protocol`) on port
  30004, where ur-rtde's ``RTDEReceiveInterface`` reads it unchanged;
* takes control commands as JSON lines on a second port, from the test
  suite's stand-in for ``RTDEControlInterface`` (ur-rtde's real control
  interface uploads URScript to port 30003, which nothing here can run).

It must be a separate process: ur-rtde's constructors block holding the GIL.
Run it as ``python -m sim.ur_controller SETUP.toml``; it writes
``READY <rtde port> <command port>`` on a line when it listens.

Commands, one JSON object per line, ``{"id": n, "cmd": ..., ...}``; each gets
a reply line ``{"id": n, "ok": true, ...}`` (``"ok": false, "error": ...``),
blocking moves when the move ends: ``moveJ`` (q, speed, acceleration,
asynchronous), ``moveL`` (pose [x, y, z, rx, ry, rz]: only the translation is
used, the orientation is kept), ``stopL``/``stopJ``, ``zeroFtSensor``,
``unlockProtectiveStop``, ``inject`` (fault: a :mod:`sim.faults` class name,
args), ``drop`` (close every connection: a connection loss), ``status``,
``forward_kinematics`` (q, tcp_offset: the controller's model), ``true_tcp``
(q: readings; verification only), ``shutdown``.
"""

from __future__ import annotations

import argparse
import json
import selectors
import socket
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from calibration.errors import ProtectiveStop, RobotConnectionLost, ZerocalError
from calibration.io.setup import load_setup
from calibration.models.kinematics import tcp_pose_jacobian
from calibration.probing.robot import ControllerState
from sim import faults
from sim.config import drift_config, emulator_config
from sim.emulator import Emulator, EmulatorConfig, TickSample
from sim.rtde_protocol import RtdeProtocolServer

SAFETY_NORMAL, SAFETY_PROTECTIVE = 1, 3  # safety_mode values of the RTDE guide
STATUS_NORMAL, STATUS_PROTECTIVE = 1 << 0, 1 << 2  # safety_status_bits
ROBOT_RUNNING, RUNTIME_PLAYING = 7, 2
POWER_ON_AND_RUNNING = 0b11  # robot_status_bits: power on, program running


def rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Return the axis-angle vector (3,) of a rotation matrix (3, 3) (UR's pose format)."""
    angle = float(np.arccos(np.clip((np.trace(rot) - 1.0) / 2.0, -1.0, 1.0)))
    axis = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    if angle < 1e-9:
        return 0.5 * axis
    if np.pi - angle < 1e-6:
        w, v = np.linalg.eigh(0.5 * (rot + rot.T))
        return np.pi * v[:, int(np.argmax(w))]
    return angle / (2.0 * np.sin(angle)) * axis


@dataclass
class _Commander:
    """One command connection and its unfinished reply."""

    sock: socket.socket
    buffer: bytearray = field(default_factory=bytearray)
    waiting: int | None = None  # id of a blocking move still running


class EmulatedController:
    """Runs the emulator tick by tick behind an RTDE stream and a command port."""

    def __init__(
        self,
        emulator: Emulator,
        rtde_port: int = 30004,
        command_port: int = 0,
        speedup: float = 10.0,
    ) -> None:
        self.emu = emulator
        self.setup = emulator.setup
        self.speedup = speedup
        rate = emulator.config.sensing_rate
        self.rtde = RtdeProtocolServer(port=rtde_port, frequency=rate)
        self.selector = selectors.DefaultSelector()
        self.listener = socket.create_server(("127.0.0.1", command_port))
        self.listener.setblocking(False)
        self.selector.register(self.listener, selectors.EVENT_READ, None)
        self.commanders: list[_Commander] = []
        self.running = True
        self.last = emulator.step()

    @property
    def ports(self) -> tuple[int, int]:
        """The RTDE port and the command port."""
        return self.rtde.port, self.listener.getsockname()[1]

    def serve(self) -> None:
        """Tick at ``speedup`` times real time until a ``shutdown`` command."""
        period = self.emu.period / self.speedup
        next_tick = time.monotonic()
        while self.running:
            self.rtde.poll(0.0)
            self._poll_commands()
            self._tick()
            next_tick += period
            pause = next_tick - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            else:
                next_tick = time.monotonic()  # running late: do not try to catch up
        self.rtde.close()
        for commander in list(self.commanders):
            self._close(commander)
        self.listener.close()

    def _tick(self) -> None:
        try:
            self.last = self.emu.step()
        except ProtectiveStop:
            self._finish_moves(ok=False)
        except RobotConnectionLost:
            self._drop()
            try:
                self.emu.reconnect()
            except RobotConnectionLost:
                self.running = False  # a permanent loss: nobody can come back
            return
        if not self.emu.moving:
            self._finish_moves(ok=self.emu.state() is ControllerState.READY)
        self.rtde.publish(self._rtde_state(self.last))

    def _rtde_state(self, sample: TickSample) -> dict[str, Any]:
        tcp, rot, _ = tcp_pose_jacobian(
            self.setup.robot, sample.q_read[None], self.setup.probe.tcp_in_flange
        )
        protective = self.emu.state() is ControllerState.PROTECTIVE_STOP
        return {
            "timestamp": sample.t,
            "actual_q": sample.q_read,
            "target_q": self.emu.commanded_joints(),
            "actual_TCP_pose": np.concatenate([tcp[0], rotation_vector(rot[0])]),
            "actual_TCP_force": sample.wrench,
            "robot_mode": ROBOT_RUNNING,
            "safety_mode": SAFETY_PROTECTIVE if protective else SAFETY_NORMAL,
            "safety_status_bits": STATUS_PROTECTIVE if protective else STATUS_NORMAL,
            "runtime_state": RUNTIME_PLAYING,
            "robot_status_bits": POWER_ON_AND_RUNNING,
            "speed_scaling": 1.0,
            "target_speed_fraction": 1.0,
        }

    # -- the command port -----------------------------------------------------
    def _poll_commands(self) -> None:
        for key, _ in self.selector.select(0.0):
            if key.data is None:
                sock, _ = self.listener.accept()
                sock.settimeout(2.0)
                commander = _Commander(sock)
                self.commanders.append(commander)
                self.selector.register(sock, selectors.EVENT_READ, commander)
                continue
            commander = key.data
            try:
                data = commander.sock.recv(65536)
            except OSError:
                data = b""
            if not data:
                self._close(commander)
                continue
            commander.buffer += data
            while b"\n" in commander.buffer:
                line, _, rest = bytes(commander.buffer).partition(b"\n")
                commander.buffer = bytearray(rest)
                self._command(commander, json.loads(line))

    def _command(self, commander: _Commander, request: dict[str, Any]) -> None:
        ident, cmd = request.get("id", 0), request.get("cmd")
        reply: dict[str, Any] = {"id": ident, "ok": True}
        try:
            if cmd in ("moveJ", "moveL"):
                self._move(cmd, request)
                if not request.get("asynchronous", False):
                    commander.waiting = ident
                    return
            elif cmd in ("stopL", "stopJ"):
                self.emu.halt()
            elif cmd == "zeroFtSensor":
                self.emu.zero_ft_sensor()  # UR's tare is instantaneous
            elif cmd == "unlockProtectiveStop":
                self.emu.unlock_protective_stop()
            elif cmd == "inject":
                self.emu.inject(getattr(faults, request["fault"])(**request.get("args", {})))
            elif cmd == "drop":
                self._send(commander, reply)  # answer first, then cut every link
                self._drop()
                return
            elif cmd == "status":
                reply.update(
                    moving=self.emu.moving,
                    state=self.emu.state().value,
                    in_contact=self.emu.probe_in_contact(),
                )
            elif cmd == "forward_kinematics":
                reply["pose"] = self._forward_kinematics(request["q"], request["tcp_offset"])
            elif cmd == "true_tcp":
                reply["tcp"] = self.emu.true_tcp(np.asarray(request["q"], float)).tolist()
            elif cmd == "shutdown":
                self.running = False
            else:
                reply = {"id": ident, "ok": False, "error": f"unknown command {cmd!r}"}
        except (ZerocalError, ValueError, TypeError, KeyError) as exc:
            reply = {"id": ident, "ok": False, "error": str(exc)}
        self._send(commander, reply)

    def _move(self, cmd: str, request: dict[str, Any]) -> None:
        if cmd == "moveJ":
            self.emu.begin_joint_move(
                np.asarray(request["q"], float),
                speed=float(request.get("speed", 1.05)),
                acceleration=float(request.get("acceleration", 1.4)),
            )
            return
        current = self._rtde_state(self.last)["actual_TCP_pose"][:3]
        offset = np.asarray(request["pose"], float)[:3] - current
        # An asynchronous moveL is how the driver approaches: faults fire on it.
        self.emu.begin_linear_move(
            offset,
            speed=float(request.get("speed", 0.25)),
            approach=bool(request.get("asynchronous", False)),
        )

    def _forward_kinematics(self, q: list[float], tcp_offset: list[float]) -> list[float]:
        """Return the pose of ``tcp_offset`` (its position part) in the controller's model."""
        point = np.asarray(tcp_offset, float)[:3]
        tcp, rot, _ = tcp_pose_jacobian(self.setup.robot, np.asarray(q, float)[None], point)
        return np.concatenate([tcp[0], rotation_vector(rot[0])]).tolist()

    def _finish_moves(self, ok: bool) -> None:
        for commander in self.commanders:
            if commander.waiting is not None:
                self._send(commander, {"id": commander.waiting, "ok": ok})
                commander.waiting = None

    def _send(self, commander: _Commander, reply: dict[str, Any]) -> None:
        try:
            commander.sock.sendall(json.dumps(reply).encode() + b"\n")
        except OSError:
            self._close(commander)

    def _drop(self) -> None:
        self.rtde.drop_clients()
        for commander in list(self.commanders):
            self._close(commander)

    def _close(self, commander: _Commander) -> None:
        if commander in self.commanders:
            self.commanders.remove(commander)
            self.selector.unregister(commander.sock)
            commander.sock.close()


def main(argv: list[str] | None = None) -> int:
    """Run the emulated controller until a ``shutdown`` command."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("setup", help="cell setup TOML (its [sim] table sets the realism)")
    parser.add_argument("--offsets", default="0,0,0,0,0,0", help="hidden offsets, rad, 6 values")
    parser.add_argument("--rtde-port", type=int, default=30004)
    parser.add_argument("--command-port", type=int, default=0)
    parser.add_argument("--speedup", type=float, default=10.0)
    parser.add_argument("--rate", type=float, help="controller rate, Hz (overrides [sim])")
    parser.add_argument("--encoder-noise", type=float, help="rad (overrides [sim])")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--ideal",
        action="store_true",
        help="ignore [sim]: exact sensors, stiff rigid arm (for protocol tests)",
    )
    args = parser.parse_args(argv)
    offsets = np.array([float(v) for v in args.offsets.split(",")])
    setup = load_setup(args.setup)
    config = EmulatorConfig() if args.ideal else emulator_config(setup)
    if args.rate is not None:
        config = replace(config, sensing_rate=args.rate)
    if args.encoder_noise is not None:
        config = replace(config, encoder_noise=args.encoder_noise)
    drift = drift_config(setup, offsets)
    emulator = Emulator(setup, drift, np.random.default_rng(args.seed), config)
    controller = EmulatedController(emulator, args.rtde_port, args.command_port, args.speedup)
    sys.stdout.write("READY {} {}\n".format(*controller.ports))
    sys.stdout.flush()
    controller.serve()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
