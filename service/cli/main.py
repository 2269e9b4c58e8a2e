"""The ``zerocal`` command: parse the command line, run one command, print, decide the exit code.

The work is in :mod:`service.commands`: typed functions that return values and
raise domain errors. Each command group's module here (:mod:`~service.cli.files`,
:mod:`~service.cli.cell`, :mod:`~service.cli.study`, :mod:`~service.cli.db`,
:mod:`~service.cli.robot`, :mod:`~service.cli.serve`, :mod:`~service.cli.demo`,
:mod:`~service.cli.token`) holds its options, its handler and its output
(a table, or with ``--json`` one JSON object on stdout and nothing else
there). This module builds the parser from them, dispatches, and maps the
errors to exit codes in one table, :data:`EXIT_CODES`, keyed on the error
categories of :mod:`calibration.errors` (so an error defined beside the
emulator or a driver gets its category's code):

===  ==========================================================================
  0  success
  1  internal error: a bug (one line; the traceback with --debug or ZEROCAL_DEBUG=1)
  2  bad input: a file (with its line and the problem) or an option
  3  too few contacts or distinct poses for the unknowns
  4  poor observability
  5  unreachable poses (no inverse kinematics within the joint limits)
  6  probing failure
  7  robot error: protective stop, connection lost, simulation unstable
  8  robot driver not installed
  9  result not trustworthy (its verdict is not ok; nothing exported unless --export-anyway;
     robot calibrate: the candidate was parked or rejected by a gate)
 10  store unavailable or inconsistent (bad database URL, unreachable, unknown schema)
 11  robot busy: another run holds the robot (named), or this run lost its hold
130  interrupted (Ctrl-C); nothing written
===  ==========================================================================

A handler returns whether its result can be trusted; only this module turns
that, an error or an interrupt into a number. Progress goes to stderr, and
only when stderr is a terminal. Each command's modules are imported when it
runs, so that ``zerocal --help`` starts in well under a second.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from enum import IntEnum
from importlib import metadata
from typing import Any

from calibration.errors import (
    IKFailed,
    InputError,
    InsufficientSamples,
    PoorObservability,
    ProbingError,
    RobotError,
    ZerocalError,
)
from service.cli import cell, db, demo, files, robot, serve, study, token
from service.cli.console import Console
from service.cli.options import AddCommand, Formatter
from service.drivers.errors import DriverUnavailable
from service.store.errors import RobotLockError, StoreError


class Exit(IntEnum):
    """The exit codes of ``zerocal`` (see the module docstring)."""

    OK = 0
    INTERNAL = 1
    BAD_INPUT = 2
    TOO_FEW_SAMPLES = 3
    POOR_OBSERVABILITY = 4
    UNREACHABLE = 5
    PROBING_FAILED = 6
    ROBOT_ERROR = 7
    DRIVER_MISSING = 8
    NOT_TRUSTWORTHY = 9
    STORE = 10
    ROBOT_BUSY = 11
    INTERRUPTED = 130


# The one table from error types to exit codes. An error's code is that of the
# first class of its MRO found here, so a subclass defined anywhere (sim/,
# service/drivers/) inherits its category's code.
EXIT_CODES: dict[type[ZerocalError], Exit] = {
    InputError: Exit.BAD_INPUT,
    InsufficientSamples: Exit.TOO_FEW_SAMPLES,
    PoorObservability: Exit.POOR_OBSERVABILITY,
    IKFailed: Exit.UNREACHABLE,
    ProbingError: Exit.PROBING_FAILED,
    RobotError: Exit.ROBOT_ERROR,
    DriverUnavailable: Exit.DRIVER_MISSING,
    StoreError: Exit.STORE,
    RobotLockError: Exit.ROBOT_BUSY,
}

EXIT_MEANINGS: dict[Exit, str] = {
    Exit.OK: "success",
    Exit.INTERNAL: "internal error (a bug; --debug or ZEROCAL_DEBUG=1 shows the traceback)",
    Exit.BAD_INPUT: "bad input: a file (file, line, problem) or an option",
    Exit.TOO_FEW_SAMPLES: "too few contacts or distinct poses",
    Exit.POOR_OBSERVABILITY: "poor observability",
    Exit.UNREACHABLE: "unreachable poses",
    Exit.PROBING_FAILED: "probing failure",
    Exit.ROBOT_ERROR: "robot error (protective stop, connection lost, simulation unstable)",
    Exit.DRIVER_MISSING: "robot driver not installed",
    Exit.NOT_TRUSTWORTHY: "result not trustworthy (no export unless --export-anyway; "
    "robot calibrate: candidate parked or rejected)",
    Exit.STORE: "store unavailable or inconsistent",
    Exit.ROBOT_BUSY: "robot busy: another run holds it (or this run lost its hold)",
    Exit.INTERRUPTED: "interrupted (Ctrl-C); nothing written",
}


def exit_code(error: ZerocalError) -> Exit:
    """Return the exit code of ``error``: its most specific category in :data:`EXIT_CODES`."""
    for cls in type(error).__mro__:
        if cls in EXIT_CODES:
            return EXIT_CODES[cls]
    return Exit.INTERNAL  # a ZerocalError outside every category is a slip of ours


def _epilog() -> str:
    rows = [f"  {int(code):>3}  {meaning}" for code, meaning in EXIT_MEANINGS.items()]
    return "exit codes:\n" + "\n".join(rows)


# Each adds one command, set to its handler, in the order ``zerocal --help`` lists them.
_COMMANDS: tuple[Callable[[AddCommand], None], ...] = (
    files.add_solve_command,
    files.add_synth_command,
    files.add_plan_command,
    cell.add_probe_command,
    cell.add_calibrate_command,
    study.add_study_command,
    files.add_advise_command,
    files.add_ur_model_command,
    db.add_db_command,
    robot.add_robot_command,
    serve.add_serve_command,
    demo.add_demo_command,
    token.add_token_command,
)


def _version() -> str:
    try:
        return metadata.version("zerocal")
    except metadata.PackageNotFoundError:  # run from a checkout without installing
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    """Return the ``zerocal`` parser: one subparser per command, set to its handler."""
    parser = argparse.ArgumentParser(
        prog="zerocal",
        description=(
            "zerocal finds how far a robot arm's joint zero offsets are off, from contacts "
            "of a probe with flat plates, and writes the corrected robot model."
        ),
        epilog=_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="print the traceback of an error (also: environment ZEROCAL_DEBUG=1)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(
        name: str,
        summary: str,
        *parents: argparse.ArgumentParser,
        handler: Callable[[argparse.Namespace, Console], bool],
        **kw: Any,
    ) -> argparse.ArgumentParser:
        cmd = sub.add_parser(
            name,
            help=summary,
            description=kw.pop("description", summary[0].upper() + summary[1:] + "."),
            parents=list(parents),
            formatter_class=Formatter,
            **kw,
        )
        cmd.set_defaults(func=handler)
        return cmd

    for add in _COMMANDS:
        add(command)
    return parser


def _debug(args: argparse.Namespace) -> bool:
    return bool(args.debug) or os.environ.get("ZEROCAL_DEBUG", "") not in ("", "0")


def run(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` and return the exit code (argparse exits 2 itself)."""
    args = build_parser().parse_args(argv)
    console = Console(args.command)
    debug = _debug(args)
    try:
        return int(Exit.OK if args.func(args, console) else Exit.NOT_TRUSTWORTHY)
    except KeyboardInterrupt as exc:
        # A retract that failed after the interrupt rides on it as a note: say it.
        notes = "".join(f"; {note}" for note in getattr(exc, "__notes__", ()))
        console.error(
            "interrupted", f"{_INTERRUPTED.get(args.command, 'stopped')}; nothing written{notes}"
        )
        return Exit.INTERRUPTED
    except ZerocalError as exc:
        if debug:
            _traceback(console)
        code = exit_code(exc)
        console.error("error", str(exc))
        return code
    except Exception as exc:
        # Not raised on purpose: a bug, whatever its type (ValueError included).
        if debug:
            _traceback(console)
        console.error(
            "internal error",
            f"{type(exc).__name__}: {_one_line(exc)}"
            + ("" if debug else "; rerun with --debug for the traceback"),
        )
        return Exit.INTERNAL


_INTERRUPTED = {
    "probe": "probing stopped",
    "calibrate": "calibration run stopped",
    "study": "study stopped",
    "plan": "design stopped",
    "advise": "advice stopped",
}


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:297] + "..."


def _traceback(console: Console) -> None:
    console.progress.end()
    traceback.print_exc(file=sys.stderr)


def main() -> None:
    """Console entry point."""
    sys.exit(run())
