"""The ``zerocal`` command: parse the command line, run one command, print, decide the exit code.

The work is in :mod:`service.commands`: typed functions that return values and
raise domain errors. This module only dispatches to them, prints their
results (a table, or with ``--json`` one JSON object on stdout and nothing
else there) and maps the errors to exit codes in one table,
:data:`EXIT_CODES`, keyed on the error categories of
:mod:`calibration.errors` (so an error defined beside the emulator or a
driver gets its category's code):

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

Progress goes to stderr, and only when stderr is a terminal. Each command's
modules are imported when it runs, so that ``zerocal --help`` starts in well
under a second.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from enum import IntEnum
from importlib import metadata
from typing import TYPE_CHECKING

from calibration.errors import (
    IKFailed,
    InputError,
    InsufficientSamples,
    PoorObservability,
    ProbingError,
    RobotError,
    ZerocalError,
)
from service.cli.console import Console
from service.cli.demo import add_demo_command, demo
from service.cli.options import add_commands
from service.cli.robot import add_robot_command, robot
from service.cli.serve import add_serve_command, serve
from service.cli.token import add_token_command, token
from service.drivers.errors import DriverUnavailable
from service.store.errors import RobotLockError, StoreError

if TYPE_CHECKING:
    from calibration.identify.solver import CalibrationResult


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


def _untrustworthy(console: Console, result: CalibrationResult, exported: bool) -> Exit:
    """Return 9 after saying why ``result`` cannot be trusted; 0 when it can."""
    if result.verdict.ok:
        return Exit.OK
    note = "exported anyway (--export-anyway)" if exported else "nothing exported"
    console.error("result not trustworthy", "; ".join(result.verdict.reasons) + f"; {note}")
    return Exit.NOT_TRUSTWORTHY


# Each command: the parsed options in, the exit code out. The work is in service.commands.


def _solve(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import files

    outcome = files.solve_files(
        args.setup,
        args.samples,
        q_noise=args.q_noise,
        p_noise=args.p_noise,
        noise=args.noise,
        prior_offsets=args.prior_offsets,
        loss=args.loss,
        export_urdf=args.export_urdf,
        export_json=args.export_json,
        export_anyway=args.export_anyway,
    )
    if args.json:
        console.json(outcome.result.to_json())
    else:
        console.result(cli_format.format_result(outcome.result, len(outcome.samples)))
    return _untrustworthy(console, outcome.result, bool(outcome.exported))


def _synth(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import files

    outcome = files.synth_file(
        args.setup,
        args.output,
        n=args.count,
        true_offsets=args.true_offsets,
        q_noise=args.q_noise,
        p_noise=args.p_noise,
        noise=args.noise,
        seed=args.seed,
        cone_deg=args.cone,
    )
    console.show(args.json, outcome.to_json(), cli_format.format_synth(outcome))
    return Exit.OK


def _plan(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import files

    outcome = files.plan_file(
        args.setup,
        args.output,
        n=args.count,
        criterion=args.criterion,
        seed=args.seed,
        pool=args.pool,
        q_noise=args.q_noise,
        p_noise=args.p_noise,
        noise=args.noise,
        budget_s=args.budget_s,
    )
    console.show(args.json, outcome.to_json(), cli_format.format_plan(outcome))
    return Exit.OK


def _probe(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import cell

    outcome = cell.probe_sim(
        args.setup,
        n=args.count,
        seed=args.seed,
        poses_path=args.poses,
        design=not args.random,
        true_offsets=args.true_offsets,
        output=args.output,
        started_at=datetime.now(UTC),  # the CLI is the clock's edge
        progress=console.progress.probing,
    )
    console.show(args.json, outcome.to_json(), cli_format.format_probe(outcome))
    return Exit.OK


def _calibrate(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import cell

    outcome = cell.calibrate_sim(
        args.setup,
        n=args.count,
        seed=args.seed,
        poses_path=args.poses,
        design=not args.random,
        true_offsets=args.true_offsets,
        progress=console.progress.probing,
    )
    console.show(args.json, outcome.to_json(), cli_format.format_calibration(outcome))
    return _untrustworthy(console, outcome.calibration, exported=False)


def _study(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import study

    outcome = study.run(
        args.setup,
        args.output_dir,
        seed=args.seed,
        quick=args.quick,
        progress=console.progress.steps,
        probe_progress=console.progress.probing,
    )
    console.show(args.json, outcome.to_json(), cli_format.format_study(outcome))
    return Exit.OK


def _advise(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import files

    advice = files.advise_file(
        args.setup,
        seed=args.seed,
        q_noise=args.q_noise,
        p_noise=args.p_noise,
        noise=args.noise,
    )
    console.show(args.json, advice.to_json(), cli_format.format_advice(advice))
    return Exit.OK


def _ur_model(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import files

    outcome = files.ur_model_file(
        args.host, args.family, args.output, port=args.port, timeout=args.timeout
    )
    console.show(args.json, outcome.to_json(), cli_format.format_ur_model(outcome))
    return Exit.OK


def _db(args: argparse.Namespace, console: Console) -> Exit:
    from service.cli import format as cli_format
    from service.commands import store

    # No service config file yet: the option and the environment choose the database.
    do = store.db_upgrade if args.db_command == "upgrade" else store.db_current
    status = do(args.database_url, environ=os.environ, config={})
    console.show(args.json, status.to_json(), cli_format.format_schema(status))
    return Exit.OK


def _robot(args: argparse.Namespace, console: Console) -> Exit:
    return Exit(robot(args, console))


COMMANDS: dict[str, Callable[[argparse.Namespace, Console], Exit]] = {
    "solve": _solve,
    "synth": _synth,
    "plan": _plan,
    "probe": _probe,
    "calibrate": _calibrate,
    "study": _study,
    "advise": _advise,
    "ur-model": _ur_model,
    "db": _db,
    "robot": _robot,
    "serve": lambda args, console: Exit(serve(args, console)),
    "demo": lambda args, console: Exit(demo(args, console)),
    "token": lambda args, console: Exit(token(args, console)),
}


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
    add_commands(
        parser,
        COMMANDS,
        extras=(add_robot_command, add_serve_command, add_demo_command, add_token_command),
    )
    return parser


def _debug(args: argparse.Namespace) -> bool:
    return bool(args.debug) or os.environ.get("ZEROCAL_DEBUG", "") not in ("", "0")


def run(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` and return the exit code (argparse exits 2 itself)."""
    args = build_parser().parse_args(argv)
    console = Console(args.command)
    debug = _debug(args)
    try:
        return int(args.func(args, console))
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
