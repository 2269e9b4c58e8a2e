"""The installed ``zerocal`` script as a process: exit codes, a closed stdout, Ctrl-C."""

from __future__ import annotations

import os
import pty
import select
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.paths import ROOT
from tests.support.signals import default_sigint

ROOT = ROOT
CELL = ROOT / "examples" / "cell.toml"
EXE = Path(sys.executable).parent / "zerocal"
GUARD_S = 120  # only so a broken build cannot hang the suite; never a speed check


def zerocal(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(EXE), *args],
        capture_output=True,
        text=True,
        timeout=GUARD_S,
        check=False,
        env=env,
    )


def test_basic_exit_codes_of_the_script(tmp_path):
    assert EXE.is_file()
    version = zerocal("--version")
    assert (version.returncode, version.stdout) == (0, "zerocal 0.1.0\n")
    usage = zerocal("solve", str(CELL))  # SAMPLES missing
    assert usage.returncode == 2 and "the following arguments are required" in usage.stderr
    missing = zerocal("solve", str(CELL), str(tmp_path / "missing.csv"))
    assert missing.returncode == 2 and missing.stdout == ""
    assert missing.stderr.startswith(f"zerocal solve: error: {tmp_path / 'missing.csv'}")
    few = tmp_path / "few.csv"
    assert zerocal("synth", str(CELL), "-n", "4", "-o", str(few)).returncode == 0
    too_few = zerocal("solve", str(CELL), str(few), "--json")
    assert too_few.returncode == 3 and too_few.stdout == ""
    assert too_few.stderr.count("\n") == 1 and "Traceback" not in too_few.stderr


def test_a_closed_stdout_ends_quietly_with_the_usual_status(tmp_path):
    samples = tmp_path / "x.csv"
    assert zerocal("synth", str(CELL), "-n", "300", "-o", str(samples)).returncode == 0
    # The reader is gone before zerocal writes: its write meets a closed pipe.
    with subprocess.Popen(
        [str(EXE), "solve", str(CELL), str(samples), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    ) as process:
        assert process.stdout is not None and process.stderr is not None
        process.stdout.close()
        err = process.stderr.read()
        assert process.wait(timeout=GUARD_S) == 0
    assert err == ""


def test_a_pipe_to_head_gets_its_bytes_and_the_status_is_zero(tmp_path):
    samples = tmp_path / "x.csv"
    assert zerocal("synth", str(CELL), "-n", "40", "-o", str(samples)).returncode == 0
    shell = subprocess.run(
        [
            "bash",
            "-o",
            "pipefail",
            "-c",
            f"'{EXE}' solve '{CELL}' '{samples}' --json | head -c 100",
        ],
        capture_output=True,
        text=True,
        timeout=GUARD_S,
        check=False,
    )
    assert shell.returncode == 0, shell.stderr
    assert len(shell.stdout) == 100 and shell.stdout.startswith('{"offsets": [')
    assert "Traceback" not in shell.stderr and "BrokenPipe" not in shell.stderr


def _read_until(fd: int, needle: bytes) -> bytes:
    """Read the terminal ``fd`` until ``needle`` appears (or the process closes it)."""
    seen = b""
    while needle not in seen:
        ready, _, _ = select.select([fd], [], [], GUARD_S)
        assert ready, f"no {needle!r} on the terminal; got {seen!r}"
        try:
            chunk = os.read(fd, 4096)
        except OSError:  # the process closed the terminal: nothing more to read
            break
        if not chunk:
            break
        seen += chunk
    return seen


@pytest.mark.parametrize(
    ("command", "what"),
    [
        (["probe", str(CELL), "--random", "-n", "200", "-o", "contacts.csv"], "probing stopped"),
        (["calibrate", str(CELL), "--random", "-n", "200", "--json"], "calibration run stopped"),
        (["study", "--quick", "--output-dir", "study"], "study stopped"),
    ],
)
def test_ctrl_c_stops_a_long_command_cleanly(tmp_path, command, what):
    name = command[0]
    # stderr on a terminal, so the progress bar shows when the work has begun.
    master, slave = pty.openpty()
    with subprocess.Popen(
        [str(EXE), *command],
        stdout=subprocess.PIPE,
        stderr=slave,
        text=True,
        cwd=tmp_path,
        preexec_fn=default_sigint,  # the SIGINT sent below is not ignored however the suite runs
    ) as process:
        os.close(slave)
        try:
            before = _read_until(master, f"{name:<9} [".encode())
            process.send_signal(signal.SIGINT)
            assert process.wait(timeout=GUARD_S) == 130
            after = _read_until(master, b"nothing written")
        finally:
            os.close(master)
        assert process.stdout is not None
        assert process.stdout.read() == ""
    text = (before + after).decode().replace("\r\n", "\n")
    lines = [line for line in text.split("\n") if line.startswith("zerocal")]
    assert lines == [f"zerocal {name}: interrupted: {what}; nothing written"], text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text
    # No contacts file, no .tmp, no study files (its folder may exist, empty).
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []
