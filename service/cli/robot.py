"""``zerocal robot ...``: the robot commands and their options.

Their handlers are in :mod:`service.cli.robot_handlers`. Times are ISO 8601
with a zone, given and shown; a time without one is refused.
"""

from __future__ import annotations

import argparse
import getpass
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

from calibration.errors import InputError
from service.cli.options import Formatter, count, database_url_option, in_range, six_offsets
from service.config.defaults import DEFAULT_THRESHOLD_MM
from service.store.intervals import parse_every


def _negative_first(option: str) -> str:
    """Return the help note for six values: argparse takes ``-0.01,0,...`` for an option."""
    return f"; a negative first value needs '=': {option}=-0.01,..."


def aware_time(text: str) -> datetime:
    """Return the ISO 8601 time ``text``; a time without a zone is refused (argparse error).

    ``Z`` (or RFC 3339's ``z``) is UTC. A date alone is refused too: Python
    3.11 reads ``2026-12-15+01:00`` as 01:00 without a zone.
    """
    iso = text[:-1] + "+00:00" if text[-1:] in ("Z", "z") else text
    try:
        value = datetime.fromisoformat(iso)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not an ISO 8601 time: {text!r}") from exc
    example = value.replace(tzinfo=None).isoformat()
    if "T" not in iso and " " not in iso:
        example = f"{value.date().isoformat()}T00:00:00"
        raise argparse.ArgumentTypeError(
            f"{text!r} is a date alone, without a time zone: give a time and a zone, "
            f"e.g. {example}Z or {example}+01:00"
        )
    if value.tzinfo is None or value.utcoffset() is None:
        raise argparse.ArgumentTypeError(
            f"{text!r} has no time zone: give one, e.g. {example}Z or {example}+01:00"
        )
    return value


def _every(text: str) -> Any:
    try:
        return parse_every(text)
    except InputError as exc:  # HistoryError: an argparse error (exit 2), not a traceback
        raise argparse.ArgumentTypeError(str(exc)) from exc


def _who_default() -> str:
    try:
        return getpass.getuser()
    except (OSError, KeyError):  # no login name (a container without passwd entry)
        return "operator"


def _parent(*, output: str = "json") -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False, parents=[database_url_option()])
    if output == "json":
        parent.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    elif output == "table":
        shown = parent.add_mutually_exclusive_group()
        shown.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        shown.add_argument("--csv", action="store_true", help="print CSV on stdout")
    return parent


def _who() -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument(
        "--who", default=_who_default(), help="the operator's name, kept with every change"
    )
    return parent


def _name() -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument("name", metavar="NAME", help="the robot's name in the store")
    return parent


def _reason(required: bool) -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument(
        "--reason",
        required=required,
        default=None if required else "operator request",
        help="why (kept in the run or the event)",
    )
    return parent


def add_robot_command(command: Callable[..., argparse.ArgumentParser]) -> None:
    """Add ``zerocal robot`` and its subcommands."""
    robot = command("robot", "the store's robots: add, check, calibrate, versions, history")
    sub = robot.add_subparsers(
        dest="robot_command",
        required=True,
        metavar="SUBCOMMAND",
        help="what to do with a robot; zerocal robot SUBCOMMAND --help for its options",
    )

    def add(name: str, summary: str, *parents: argparse.ArgumentParser) -> argparse.ArgumentParser:
        return sub.add_parser(
            name,
            help=summary,
            description=summary[0].upper() + summary[1:] + ".",
            parents=list(parents),
            formatter_class=Formatter,
        )

    _robot_commands(add)
    _run_commands(add)
    _record_commands(add)
    _version_commands(add)
    _schedule_commands(add)


def _robot_commands(add: Callable[..., argparse.ArgumentParser]) -> None:
    """``add``, ``list``, ``show``: the robots themselves."""
    new = add(
        "add",
        "store a robot: its setup, driver and settings; version 0 active",
        _name(),
        _parent(),
        _who(),
    )
    new.add_argument("--setup", type=Path, required=True, metavar="FILE", help="cell setup (TOML)")
    new.add_argument(
        "--driver", choices=("sim", "ur"), required=True, help="emulated arm or UR arm"
    )
    new.add_argument("--host", help="the UR controller's address (--driver ur)")
    new.add_argument(
        "--config", type=Path, metavar="FILE", help="the robot's settings (TOML; see README)"
    )
    new.add_argument(
        "--prior-offsets",
        type=six_offsets,
        metavar="O1,...,O6",
        help="version 0's offsets [rad] (default 0)" + _negative_first("--prior-offsets"),
    )
    new.add_argument(
        "--true-offsets",
        type=six_offsets,
        metavar="O1,...,O6",
        help="the emulated arm's hidden offsets at time 0 [rad] (--driver sim; "
        "default: the demo's few mrad)" + _negative_first("--true-offsets"),
    )
    add("list", "list the robots with their active versions", _parent())
    add("show", "show a robot: settings, active version, last run, lock", _name(), _parent())


def _run_commands(add: Callable[..., argparse.ArgumentParser]) -> None:
    """``check``, ``calibrate``, ``force``: runs on a robot."""
    check = add(
        "check",
        "touch the robot's check poses now and store the contacts",
        _name(),
        _parent(),
        _who(),
    )
    check.add_argument(
        "-n",
        "--count",
        type=count(50),
        default=None,
        help="check contacts (default: the robot's config)",
    )
    cal = add(
        "calibrate",
        "calibrate now: design, probe, solve, gate, store",
        _name(),
        _parent(),
        _who(),
        _reason(False),
    )
    cal.add_argument(
        "--budget",
        type=in_range(60.0, 36000.0, "s"),
        default=None,
        metavar="S",
        help="cell time the run may take [s] (default: the robot's config)",
    )
    add(
        "force",
        "ask the scheduler for a calibration in the next idle window",
        _name(),
        _parent(),
        _who(),
        _reason(True),
    )


def _record_commands(add: Callable[..., argparse.ArgumentParser]) -> None:
    """``history``, ``runs``: what the store recorded of a robot."""
    history = add(
        "history", "the robot's accuracy estimates over time", _name(), _parent(output="table")
    )
    history.add_argument(
        "--since", type=aware_time, metavar="T", help="from this time (ISO 8601 with a zone)"
    )
    history.add_argument(
        "--until", type=aware_time, metavar="T", help="before this time (ISO 8601 with a zone)"
    )
    history.add_argument(
        "--every", type=_every, metavar="INTERVAL", help="one row per interval: 30s, 15min, 1h, 1d"
    )
    runs = add("runs", "the robot's runs, newest first", _name(), _parent(output="table"))
    runs.add_argument("--limit", type=count(100000), default=None, help="at most this many runs")


def _version_commands(add: Callable[..., argparse.ArgumentParser]) -> None:
    """``versions``, ``activate``, ``rollback``, ``export``, ``knock``."""
    add(
        "versions", "the robot's offset versions and their events", _name(), _parent(output="table")
    )
    act = add(
        "activate", "make a version the active one", _name(), _parent(), _who(), _reason(True)
    )
    act.add_argument(
        "version", type=count(10**9, low=0), metavar="VERSION", help="the version number"
    )
    add(
        "rollback",
        "make the previously active version active again",
        _name(),
        _parent(),
        _who(),
        _reason(True),
    )
    export = add(
        "export",
        "write a version as a calibrated URDF or an offsets JSON",
        _name(),
        _parent(output="none"),
    )
    export.add_argument(
        "--version",
        type=count(10**9, low=0),
        default=None,
        help="the version (default: the active one)",
    )
    export.add_argument("--urdf", type=Path, metavar="FILE", help="calibrated URDF to write")
    export.add_argument(
        "--json",
        dest="json_file",
        type=Path,
        metavar="FILE",
        help="offsets JSON to write; with it, the summary on stdout is JSON too",
    )
    knock = add(
        "knock", "knock a sim robot's emulated arm (its true offsets step)", _name(), _parent()
    )
    knock.add_argument(
        "--delta",
        type=six_offsets,
        required=True,
        metavar="D1,...,D6",
        help="the step [rad]" + _negative_first("--delta"),
    )


def _schedule_commands(add: Callable[..., argparse.ArgumentParser]) -> None:
    """``plan``, ``jobs``: the cell controller's production plan and the jobs' traceability."""
    plan = add("plan", "store the cell controller's production plan (JSON)", _name(), _parent())
    plan.add_argument("path", type=Path, metavar="PLAN", help="the production plan (JSON)")
    jobs = add(
        "jobs",
        "the robot's production jobs with the version and error bound they ran with",
        _name(),
        _parent(output="table"),
    )
    jobs.add_argument(
        "--suspect",
        action="store_true",
        help="only the jobs to inspect: the error bound over the threshold, or after a knock",
    )
    jobs.add_argument(
        "--threshold",
        type=in_range(0.001, 100.0, "mm"),
        default=DEFAULT_THRESHOLD_MM,
        metavar="MM",
        help="the TCP error the cell tolerates [mm]",
    )
