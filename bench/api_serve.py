"""One real ``zerocal serve`` process for bench/api.py (and its test): start, find, stop.

The process runs on its own config (``[api] port = 0``: a free port the
process picks; ``[opcua] enabled = false``; ``tick_s = 3600``: the
scheduler's first tick, at start, is its only one in a bench), with its
JSON log on stderr written to a file in the bench's folder (a pipe nobody
reads would block the server once full). :func:`serving` yields once the
log's ``listening`` line has given the API's URL and the first tick has
logged a decision for every robot: the tick runs in the same process, and
the load should not be measured against it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ZEROCAL = Path(sys.executable).with_name("zerocal")
ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 30.0


class ServeFailed(RuntimeError):
    """``zerocal serve`` exited or did not get ready in time (its log's tail is in the message)."""


@dataclass(frozen=True)
class Served:
    """A running ``zerocal serve``: its API's base URL (``.../api/v1``), OPC UA URL, pid, log."""

    api: str
    opcua: str | None  # None: OPC UA off
    pid: int
    log: Path

    def log_lines(self) -> list[dict[str, Any]]:
        """Return the JSON lines of the process's log so far (others skipped)."""
        return _json_lines(self.log)

    def error_lines(self) -> list[str]:
        """Return the log's lines of level error (or critical), as text."""
        return [
            json.dumps(line)
            for line in self.log_lines()
            if line.get("level") in ("error", "critical")
        ]


def config_text(url: str, opcua_port: int | None = None) -> str:
    """Return the service config (TOML) for the store at ``url``; OPC UA on ``opcua_port``."""
    opcua = "enabled = false" if opcua_port is None else f"port = {int(opcua_port)}"
    return (
        f"[store]\nurl = {json.dumps(url)}\n\n"
        '[service]\ntick_s = 3600\nlog_level = "info"\n\n'
        "[api]\nport = 0\n\n"
        f"[opcua]\n{opcua}\n"
    )


@contextmanager
def serving(
    url: str, folder: Path, robots: tuple[str, ...], *, opcua_port: int | None = None
) -> Iterator[Served]:
    """Run ``zerocal serve`` on ``url`` (files in ``folder``); yield it ready, stop it after.

    ``opcua_port``: serve OPC UA on loopback there (None: OPC UA off, as in the bench).
    """
    config = folder / "zerocal.toml"
    config.write_text(config_text(url, opcua_port), encoding="utf-8")
    log = folder / "serve.log"
    env = {k: v for k, v in os.environ.items() if k != "ZEROCAL_DATABASE_URL"}
    with log.open("w", encoding="utf-8") as stderr:
        process = subprocess.Popen(
            [str(ZEROCAL), "serve", "--config", str(config), "--database-url", url],
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
        )
    try:
        api, opcua = _wait_ready(process, log, set(robots))
        yield Served(api=api, opcua=opcua, pid=process.pid, log=log)
    finally:
        _stop(process)


def _wait_ready(
    process: subprocess.Popen[bytes], log: Path, robots: set[str]
) -> tuple[str, str | None]:
    """Return the API's and OPC UA's URLs once the process listens and has judged every robot."""
    deadline = time.monotonic() + START_TIMEOUT_S
    listening: dict[str, Any] | None = None
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise ServeFailed(f"zerocal serve exited with {process.returncode}:\n{_tail(log)}")
        lines = _json_lines(log)
        for line in lines:
            if line.get("event") == "listening" and isinstance(line.get("api"), str):
                listening = line
        judged = {line.get("robot") for line in lines if "decision" in line}
        if listening is not None and robots <= judged:
            opcua = listening.get("opcua")
            return listening["api"].rstrip("/"), opcua if isinstance(opcua, str) else None
        time.sleep(0.1)
    raise ServeFailed(f"zerocal serve not ready in {START_TIMEOUT_S:.0f} s:\n{_tail(log)}")


def _stop(process: subprocess.Popen[bytes]) -> None:
    """SIGTERM the process and wait; kill it if it does not exit in time."""
    if process.poll() is not None:
        return
    process.send_signal(signal.SIGTERM)
    try:
        process.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def _json_lines(log: Path) -> list[dict[str, Any]]:
    lines = []
    for text in log.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            line = json.loads(text)
        except ValueError:
            continue  # a line not (yet) whole, or not ours (a library's warning)
        if isinstance(line, dict):
            lines.append(line)
    return lines


def _tail(log: Path, n: int = 20) -> str:
    return "\n".join(log.read_text(encoding="utf-8", errors="replace").splitlines()[-n:])


def cpu_seconds(pid: int) -> float:
    """Return the user + system CPU time [s] of process ``pid`` so far (Linux /proc; NaN else)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    # After the command's closing parenthesis: utime and stime are fields 14 and 15 of stat(5).
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
