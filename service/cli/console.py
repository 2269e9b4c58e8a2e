"""Where the ``zerocal`` command's output goes: results on stdout, progress and errors on stderr.

Progress is drawn only when stderr is a terminal (a log file would fill with
carriage-return bars) and is ended before any message that follows it. A
reader that closes stdout early (``zerocal solve --json | head -c 100``) ends
the output quietly, without a BrokenPipeError.
"""

from __future__ import annotations

import json
import os
import sys
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from calibration.probing.result import ProbingProgress


class Progress:
    """A progress bar on one terminal line of ``stream``; silent unless ``enabled``.

    ``end()`` closes an unfinished line, so an error message that follows
    starts on a line of its own.
    """

    def __init__(self, stream: TextIO, label: str, *, enabled: bool) -> None:
        self.stream, self.label, self.enabled = stream, label, enabled
        self._open = False

    def show(self, done: int, total: int, detail: str = "") -> None:
        """Draw ``done`` of ``total``; the line ends when they are equal."""
        if not self.enabled:
            return
        bar = "#" * (30 * done // max(total, 1))
        finished = done >= total
        # Marked open before the write: stderr writes through at once, and a
        # Ctrl-C right after must still find the line to end.
        line = f"\r{self.label} [{bar:<30}] {done}/{total}{detail}" + ("\n" if finished else "")
        self._open = True
        self.stream.write(line)
        self._open = not finished
        self.stream.flush()

    def probing(self, update: ProbingProgress) -> None:
        """Draw a probing run's progress (a ``probe_contacts`` callback)."""
        done = update.recorded + update.failed
        self.show(done, update.n_poses, f", {update.failed} failed")

    def steps(self, done: int, total: int) -> None:
        """Draw a study's progress, at most about a hundred times per run."""
        if done % max(total // 100, 1) == 0 or done == total:
            self.show(done, total)

    def end(self) -> None:
        """End an unfinished progress line."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False


def _stderr_is_terminal() -> bool:
    return sys.stderr.isatty()


class Console:
    """Where a command's output goes: stdout for results, stderr for progress and errors."""

    def __init__(self, command: str) -> None:
        self.command = command
        self.progress = Progress(sys.stderr, f"{command:<9}", enabled=_stderr_is_terminal())

    def result(self, text: str) -> None:
        """Print a result on stdout; a reader that went away (``| head``) ends it quietly."""
        try:
            sys.stdout.write(text + "\n")
            sys.stdout.flush()
        except BrokenPipeError:
            _discard_stdout()

    def json(self, doc: dict[str, object] | list[dict[str, object]]) -> None:
        """Print ``doc`` as one line of strict JSON (no NaN or Infinity)."""
        self.result(json.dumps(doc, allow_nan=False))

    def show(self, as_json: bool, doc: dict[str, object], text: str) -> None:
        """Print the result as JSON or as text."""
        if as_json:
            self.json(doc)
        else:
            self.result(text)

    def error(self, kind: str, message: str) -> None:
        """Print ``zerocal COMMAND: KIND: MESSAGE`` on stderr, after ending any progress line."""
        self.progress.end()
        sys.stderr.write(f"zerocal {self.command}: {kind}: {message}\n")
        sys.stderr.flush()


def _discard_stdout() -> None:
    """Point stdout at /dev/null once its reader has gone.

    Python flushes stdout again at exit; into a closed pipe that would print
    a BrokenPipeError and change the exit status.
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
