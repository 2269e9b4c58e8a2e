"""A calibration in a process of its own that stops dead at a named phase, and its test driver.

As a script, ``operation_runner.py URL ROBOT PHASE [--contacts N] [--lease S]``:
imports everything, writes ``STARTED`` and waits for a line on stdin (so the
test can prepare the store meanwhile); then runs
:meth:`service.runs.operations.Operations.run_calibration` of ``ROBOT`` on the
store at ``URL`` (already migrated) with the wall clock and a phase hook. On
reaching ``PHASE`` the hook writes ``REACHED <contacts committed so far>
<PHASE>``, flushes and sleeps until the process is killed: the robot stays
held, the run ``running``, and inside ``"writing version: in transaction"``
the version's transaction stays open. A run that ends without reaching the
phase writes ``ENDED <state>`` and exits 4; refused, ``BUSY <message>`` and
exit 3.

As a module, :class:`RunnerProcess` starts the script, waits (with a
deadline) for its lines and kills it; the ``runners`` fixture ends any still
running after the test.
"""

from __future__ import annotations

import argparse
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest
from sqlalchemy import select
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from service.runs.journal import Request
from service.runs.operations import Operations
from service.store.engine import make_engine
from service.store.errors import RobotBusy
from service.store.locks import holder_alive
from service.store.models import Requester, RobotRow, Run, RunState

BUSY_EXIT = 3
ENDED_EXIT = 4
GUARD_S = 60.0  # only so that a hang fails the test instead of blocking it; never a speed check
SCRIPT = Path(__file__).resolve()


def main() -> int:
    """Run the script (see the module docstring); return its exit status."""
    parser = argparse.ArgumentParser()
    parser.add_argument("url")
    parser.add_argument("robot")
    parser.add_argument("phase")
    parser.add_argument("--contacts", type=int, default=20)
    parser.add_argument("--lease", type=float, default=30.0)
    args = parser.parse_args()
    _say("STARTED")
    sys.stdin.readline()
    committed = 0

    def hook(phase: str) -> None:
        nonlocal committed
        if phase.startswith("probing: contact "):
            committed = int(phase.rpartition(" ")[2])
        if phase == args.phase:
            _say(f"REACHED {committed} {phase}")
            threading.Event().wait()  # until SIGKILL; the lock's renewal thread lives on

    engine = make_engine(args.url)
    operations = Operations(
        engine, clock=lambda: datetime.now(UTC), lease_s=args.lease, phase_hook=hook
    )
    request = Request(Requester.OPERATOR, "operation_runner", f"stop at {args.phase}")
    try:
        outcome = operations.run_calibration(args.robot, request=request, contacts=args.contacts)
    except RobotBusy as busy:
        _say(f"BUSY {busy}")
        return BUSY_EXIT
    finally:
        engine.dispose()
    _say(f"ENDED {outcome.state.value}: {outcome.reason}")
    return ENDED_EXIT


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


class RunnerProcess:
    """One ``operation_runner.py`` process: its lines as they come, its stderr in a file.

    Parameters
    ----------
    url : str
        The store (migrated, the robot added).
    robot : str
        The robot to calibrate.
    phase : str
        Where to stop (a phase-hook name, e.g. ``"probing: contact 3"``).
    stderr : Path
        File the process's stderr goes to (shown when it says something unexpected).
    contacts : int
        The most contacts the calibration plans.
    lease_s : float
        The lock's lease [s]: long, so that only a dead holder can explain a takeover.
    """

    def __init__(
        self,
        url: str,
        robot: str,
        phase: str,
        *,
        stderr: Path,
        contacts: int = 20,
        lease_s: float = 3600.0,
    ) -> None:
        self.phase = phase
        self._stderr_path = stderr
        self._stderr = stderr.open("w")
        options = ["--contacts", str(contacts), "--lease", str(lease_s)]
        self.process = subprocess.Popen(
            [sys.executable, str(SCRIPT), url, robot, phase, *options],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
        )
        self.pid = self.process.pid
        self._lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def go(self) -> None:
        """Wait for the process to be started; let it open the store and run the calibration."""
        self._expect("STARTED")
        assert self.process.stdin is not None
        self.process.stdin.write("go\n")
        self.process.stdin.flush()

    def reached(self) -> int:
        """Wait for the phase; return how many contacts the run had committed by then."""
        words = self._expect("REACHED").split(" ", 2)
        assert words[2] == self.phase, words
        return int(words[1])

    def kill(self) -> None:
        """Kill the process with SIGKILL (no cleanup of any kind runs) and reap it."""
        self.process.send_signal(signal.SIGKILL)
        assert self.process.wait(timeout=GUARD_S) == -signal.SIGKILL, self.stderr()

    def stderr(self) -> str:
        """Return what the process wrote on stderr so far."""
        self._stderr.flush()
        return self._stderr_path.read_text()

    def close(self) -> None:
        """Kill the process if it still runs; close its pipes."""
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait(timeout=GUARD_S)
        for pipe in (self.process.stdin, self.process.stdout):
            if pipe is not None:
                pipe.close()
        self._stderr.close()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)  # end of output: the process ended

    def _expect(self, word: str) -> str:
        deadline = time.monotonic() + GUARD_S
        while True:
            try:
                line = self._lines.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                pytest.fail(f"no {word} from the runner within {GUARD_S} s\n{self.stderr()}")
            if line is None:
                status = self.process.wait(timeout=GUARD_S)
                pytest.fail(f"the runner ended (status {status}) before {word}\n{self.stderr()}")
            if line.startswith(word):
                return line
            pytest.fail(f"the runner said {line!r} where {word} was due\n{self.stderr()}")


@pytest.fixture
def runners(tmp_path: Path) -> Iterator[list[RunnerProcess]]:
    """Yield a list to put started runners in; kill any still running after the test."""
    started: list[RunnerProcess] = []
    yield started
    for runner in started:
        runner.close()


def start_runner(
    runners: list[RunnerProcess],
    url: str,
    robot: str,
    phase: str,
    tmp_path: Path,
    *,
    contacts: int = 20,
) -> RunnerProcess:
    """Start a runner (kept in ``runners`` for the fixture to end) and return it."""
    stderr = tmp_path / f"runner-{len(runners)}.stderr"
    runner = RunnerProcess(url, robot, phase, stderr=stderr, contacts=contacts)
    runners.append(runner)
    return runner


def running_run(engine: Engine, robot: str) -> int:
    """Return the id of the robot's one ``running`` run (fails unless there is exactly one)."""
    with Session(engine) as session:
        ids = session.scalars(
            select(Run.id)
            .join(RobotRow, RobotRow.id == Run.robot_id)
            .where(RobotRow.name == robot, Run.state == RunState.RUNNING.value)
        ).all()
    assert len(ids) == 1, f"running runs of {robot!r}: {ids}"
    return ids[0]


def wait_until_unheld(engine: Engine, robot_id: int) -> None:
    """Return once no live holder has the robot, after its holder was killed.

    SQLite: at once (the row names a pid of this host that is gone).
    PostgreSQL: once the server has seen the killed holder's connection close,
    which frees its advisory lock (a moment after the kill, not at it).
    """
    now = datetime.now(UTC)
    if engine.dialect.name == "sqlite":
        assert not holder_alive(engine, robot_id, clock=lambda: now), (
            "a dead holder counts as alive"
        )
        return
    deadline = time.monotonic() + GUARD_S
    while holder_alive(engine, robot_id, clock=lambda: now):
        assert time.monotonic() < deadline, f"advisory lock still held {GUARD_S} s after the kill"
        time.sleep(0.02)


if __name__ == "__main__":
    sys.exit(main())
