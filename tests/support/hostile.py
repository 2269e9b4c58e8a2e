"""The ``zerocal`` command as a hostile user meets it: run it, look at what it left.

Shared by the hostile-user tests: a command line run through the entry point
(its exit code, stdout and stderr), and the files a run left behind, so that
"nothing written" includes no ``.tmp``. :func:`zerocal` runs it in-process
(what the installed script's ``main`` runs, without the two seconds of imports
a process pays each time); :func:`script` runs the installed script as a
process, for what only a process shows (a limit set in the child, a closed
stdout, a terminal, signals; see also test_cli_process.py).
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from service.cli.main import run
from tests.support.paths import ROOT

ROOT = ROOT
CELL = ROOT / "examples" / "cell.toml"
CELL_TEXT = CELL.read_text(encoding="utf-8")
SAMPLES = ROOT / "examples" / "samples.csv"
EXE = Path(sys.executable).parent / "zerocal"
NOISE = ("--q-noise", "0.0005", "--p-noise", "0.001")
GUARD_S = 180  # only so that a broken build cannot hang the suite; never a speed check


def script(
    *args: object,
    cwd: Path,
    preexec_fn: Callable[[], None] | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run the installed ``zerocal`` with ``args`` in ``cwd``; stdout and stderr captured."""
    return subprocess.run(
        [str(EXE), *map(str, args)],
        capture_output=True,
        text=True,
        timeout=GUARD_S,
        check=False,
        cwd=cwd,
        preexec_fn=preexec_fn,
    )


def zerocal(*args: object, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``zerocal ARGS`` in-process in ``cwd``: the exit code the script would exit with.

    :func:`service.cli.main.run` is what the script's ``main`` calls before
    ``sys.exit``; argparse's own exits (usage errors 2, ``--help`` 0) are
    caught. ``sys.stdout`` and ``sys.stderr`` are captured as text (not
    terminals, as a process's pipes) and the working folder is ``cwd`` (when
    given) for the call only.
    """
    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    before = Path.cwd()
    os.chdir(cwd or before)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = run(argv)
            except SystemExit as exc:
                code = _exit_status(exc, err)
    finally:
        os.chdir(before)
    return subprocess.CompletedProcess([str(EXE), *argv], code, out.getvalue(), err.getvalue())


def _exit_status(exc: SystemExit, err: io.StringIO) -> int:
    """Return the status ``sys.exit`` gives for ``exc`` (a message: printed, status 1)."""
    if exc.code is None or isinstance(exc.code, int):
        return int(exc.code or 0)
    err.write(f"{exc.code}\n")
    return 1


def files_in(folder: Path) -> set[str]:
    """Return everything under ``folder`` but its folders (files, links, FIFOs), relative."""
    found = folder.rglob("*")
    return {str(p.relative_to(folder)) for p in found if p.is_symlink() or not p.is_dir()}


def error_line(run: subprocess.CompletedProcess[str], command: str) -> str:
    """Return the one error line of a failed run; nothing else on stderr, nothing on stdout."""
    assert "Traceback" not in run.stderr, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.startswith("zerocal")]
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith(f"zerocal {command}: "), lines[0]
    return lines[0]


def setup_file(folder: Path, name: str, *replacements: tuple[str, str]) -> Path:
    """Write the example cell with each (old, new) text replaced; return its path."""
    text = CELL_TEXT
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path
