"""``zerocal robot ...``: the store's robots, with the commands' options, handlers and output.

Each subcommand's options are below (``add_robot_command``), then its handler
and the text, JSON or CSV (``--csv``, for history, runs, versions and jobs) it
prints. The handlers are thin: each parses nothing itself and calls one typed
function of :mod:`service.commands.robot`, :mod:`service.commands.robot_versions`
or :mod:`service.commands.schedule`, imported when it runs (``zerocal --help``
loads no store). Times are ISO 8601 with a zone, given and shown; a time
without one is refused.
"""

from __future__ import annotations

import argparse
import csv
import getpass
import io
import math
import os
from collections.abc import Callable, Sequence
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from calibration.errors import InputError
from service.cli.console import Console
from service.cli.options import (
    AddCommand,
    Formatter,
    count,
    database_url_option,
    in_range,
    six_offsets,
)
from service.config.defaults import DEFAULT_THRESHOLD_MM
from service.store.intervals import parse_every

if TYPE_CHECKING:
    import numpy as np

    from service.commands.robot import RobotDetail
    from service.drivers.emulated import ArmState
    from service.runs import context
    from service.runs.monitor import MonitorUpdate
    from service.runs.operations import CalibrationOutcome, CheckOutcome
    from service.store.registry import EventRecord, RobotRecord, VersionRecord

# The options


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


def add_robot_command(command: AddCommand) -> None:
    """Add ``zerocal robot`` and its subcommands."""
    robot = command(
        "robot", "the store's robots: add, check, calibrate, versions, history", handler=_robot
    )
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
        "write a version as a calibrated URDF, a model JSON or a UR calibration.conf",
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
    export.add_argument(
        "--ur-calibration",
        dest="ur_calibration",
        type=Path,
        metavar="FILE",
        help="a UR arm's calibration.conf to write: DH deltas fitted to the model "
        "(the fit's error is printed)",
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


# The handlers: one per subcommand, in a store opened for the command


def _robot(args: argparse.Namespace, console: Console) -> bool:
    """Run ``zerocal robot SUBCOMMAND``."""
    from service.runs import context

    with context.open_store(args.database_url, environ=os.environ, config={}) as store:
        return _HANDLERS[args.robot_command](store, args, console)


def _add(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands
    from service.commands.robot_versions import robot_json

    record = commands.robot_add(
        store,
        args.name,
        setup=args.setup,
        driver=args.driver,
        who=args.who,
        host=args.host,
        config_path=args.config,
        prior_offsets=args.prior_offsets,
        true_offsets=args.true_offsets,
    )
    console.show(args.json, robot_json(record), robot_added(record))
    return True


def _list(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands
    from service.commands.robot_versions import robot_json

    records = commands.robot_list(store)
    console.show(args.json, {"robots": [robot_json(r) for r in records]}, robot_table(records))
    return True


def _show(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands

    detail = commands.robot_show(store, args.name)
    console.show(args.json, detail_json(detail), detail_text(detail))
    return True


def _check(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands

    outcome = commands.robot_check(store, args.name, n=args.count, who=args.who)
    console.show(args.json, outcome.to_json(), check_text(outcome))
    return True


def _calibrate(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands

    outcome = commands.robot_calibrate(
        store, args.name, reason=args.reason, who=args.who, budget_s=args.budget
    )
    console.show(args.json, outcome.to_json(), calibration_text(outcome))
    if outcome.activated:
        return True
    console.error("not activated", not_activated(outcome))
    return False  # exit 9: parked or rejected, see the gates


def _force(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands

    run = commands.robot_force(store, args.name, reason=args.reason, who=args.who)
    console.show(
        args.json,
        run.to_json(),
        f"run {run.id}: calibration of {run.robot} planned; the scheduler serves it "
        "in the next idle window that fits",
    )
    return True


def _history(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands

    listing = commands.robot_history(
        store, args.name, since=args.since, until=args.until, every=args.every
    )
    show_table(console, args, listing.to_json(), listing.rows(), listing.columns())
    return True


def _runs(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands

    runs = commands.robot_runs(store, args.name, limit=args.limit)
    docs = [r.to_json() for r in runs]
    show_table(console, args, {"robot": args.name, "runs": docs}, docs, RUN_COLUMNS)
    return True


def _versions(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot_versions as versions

    listing = versions.robot_versions(store, args.name)
    if args.json:  # a list of versions, each with its events
        console.json(versions.versions_json(listing))
        return True
    if args.csv:
        show_table(console, args, {}, [version_row(v) for v in listing.versions], VERSION_COLUMNS)
        return True
    console.result(versions_text(listing.versions) + "\n" + events_text(listing.events))
    return True


def _activate(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot_versions as versions

    record = versions.robot_activate(
        store, args.name, args.version, reason=args.reason, who=args.who
    )
    console.show(
        args.json,
        versions.version_json(record),
        f"{record.robot}: version {record.version} active (hash {record.hash[:12]})",
    )
    return True


def _rollback(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot_versions as versions

    record = versions.robot_rollback(store, args.name, reason=args.reason, who=args.who)
    console.show(
        args.json,
        versions.version_json(record),
        f"{record.robot}: rolled back to version {record.version} (hash {record.hash[:12]})",
    )
    return True


def _export(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot_versions as versions

    outcome = versions.robot_export(
        store,
        args.name,
        version=args.version,
        urdf=args.urdf,
        json_path=args.json_file,
        ur_calibration_path=args.ur_calibration,
    )
    text = f"{args.name}: version {outcome.version.version} written to " + ", ".join(
        str(p) for p in outcome.written
    )
    if outcome.ur is not None:
        text += "\n" + outcome.ur.fit_summary()
    console.show(args.json_file is not None, outcome.to_json(), text)
    return True


def _knock(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import robot as commands

    state = commands.robot_knock(store, args.name, args.delta)
    console.show(
        args.json,
        arm_json(state),
        f"{args.name}: emulated arm knocked at t = {state.emulated_time_s:.0f} s",
    )
    return True


def _plan(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import schedule as schedule_commands

    stored = schedule_commands.robot_plan(store, args.name, args.path)
    windows = len(stored.windows)
    console.show(
        args.json,
        stored.to_json(),
        f"{args.name}: plan {stored.plan_id} stored, {len(stored.plan.jobs)} jobs, "
        f"{windows} idle windows",
    )
    return True


def _jobs(store: context.Store, args: argparse.Namespace, console: Console) -> bool:
    from service.commands import schedule as schedule_commands

    found = schedule_commands.robot_jobs(
        store, args.name, suspect=args.suspect, threshold_m=args.threshold * 1e-3
    )
    docs = [j.to_json() for j in found]
    columns = ("job", "start", "end", "version", "error_bound_m", "suspect")
    show_table(console, args, {"robot": args.name, "jobs": docs}, docs, columns)
    return True


_HANDLERS: dict[str, Callable[[context.Store, argparse.Namespace, Console], bool]] = {
    "add": _add,
    "list": _list,
    "show": _show,
    "check": _check,
    "calibrate": _calibrate,
    "force": _force,
    "history": _history,
    "runs": _runs,
    "versions": _versions,
    "activate": _activate,
    "rollback": _rollback,
    "export": _export,
    "knock": _knock,
    "plan": _plan,
    "jobs": _jobs,
}


# The output: text, JSON and CSV of the records

RUN_COLUMNS = (
    "run",
    "kind",
    "state",
    "phase",
    "requested_by",
    "requester",
    "reason",
    "state_reason",
    "created_at",
    "started_at",
    "ended_at",
    "cell_time_s",
    "contacts",
)
VERSION_COLUMNS = (
    "version",
    "state",
    "level",
    "active",
    "hash",
    "created_at",
    "run",
    *(f"o{j}" for j in range(1, 7)),
    *(f"std{j}" for j in range(1, 7)),
)


def _mrad(values: np.ndarray) -> str:
    return " ".join(f"{v * 1e3:+.3f}" for v in values)


def robot_added(record: RobotRecord) -> str:
    """Return the line ``robot add`` prints."""
    return (
        f"robot {record.name} added ({record.driver}"
        + (f" at {record.address}" if record.address else "")
        + f"); version 0 active, offsets [mrad] {_mrad(record.active.offsets)}"
    )


def robot_table(records: Sequence[RobotRecord]) -> str:
    """Return one line per robot."""
    if not records:
        return "no robots in the store (zerocal robot add NAME --setup FILE --driver sim|ur)"
    lines = [f"{'name':<20} {'driver':<6} {'active':>6}  hash          offsets [mrad]"]
    for r in records:
        lines.append(
            f"{r.name:<20} {r.driver:<6} {r.active.version:>6}  "
            f"{r.active.hash[:12]}  {_mrad(r.active.offsets)}"
        )
    return "\n".join(lines)


def arm_json(state: ArmState) -> dict[str, object]:
    """Return the emulated arm's hidden state as a JSON object."""
    return {
        "emulated_time_s": state.emulated_time_s,
        "true_offsets": state.true_offsets.tolist(),
        "knocks": state.knocks,
    }


def lock_json(detail: RobotDetail) -> dict[str, object] | None:
    """Return who holds (or, after a crash, last held) the robot, as a JSON object."""
    lock = detail.lock
    if lock is None:
        return None
    return {
        "run": lock.run_id,
        "run_kind": lock.run_kind,
        "holder": lock.shown_holder,
        "taken_at": lock.taken_at.isoformat(),
        "lease_until": lock.lease_until.isoformat(),
    }


def detail_json(detail: RobotDetail) -> dict[str, object]:
    """Return ``robot show`` as a JSON object."""
    from service.commands.robot_versions import robot_json

    lock = detail.lock
    return {
        **robot_json(detail.robot),
        "config": detail.config.to_json(),
        "last_run": None if detail.last_run is None else detail.last_run.to_json(),
        "lock": None if lock is None else lock_json(detail),
        "emulated_arm": None if detail.arm is None else arm_json(detail.arm),
    }


def detail_text(detail: RobotDetail) -> str:
    """Return ``robot show`` as text."""
    r, active = detail.robot, detail.robot.active
    lines = [
        f"robot {r.name}: driver {r.driver}" + (f" at {r.address}" if r.address else ""),
        f"  setup sha256 {r.setup_sha256[:16]}, added {r.created_at.isoformat()}",
        f"  active version {active.version} (hash {active.hash[:12]}), "
        f"offsets [mrad] {_mrad(active.offsets)}",
    ]
    if active.std is not None:
        lines.append("  std [mrad] " + _std_mrad(active.std))
    run = detail.last_run
    lines.append(
        "  last run: none"
        if run is None
        else f"  last run {run.id}: {run.kind} {run.state} ({run.state_reason or run.phase})"
    )
    lock = detail.lock
    lines.append(
        "  lock: free"
        if lock is None
        else f"  lock: {lock.shown_holder}"
        + ("" if lock.run_id is None else f", run {lock.run_id} ({lock.run_kind})")
        + f", since {lock.taken_at.isoformat()}"
    )
    if detail.arm is not None:
        lines.append(
            f"  emulated arm: t = {detail.arm.emulated_time_s:.0f} s, "
            f"true offsets [mrad] {_mrad(detail.arm.true_offsets)}"
        )
    c = detail.config
    lines.append(
        f"  settings: check {c.check_contacts} contacts; calibration up to "
        f"{c.calibration_contacts} contacts in {c.calibration_budget_s:.0f} s"
    )
    return "\n".join(lines)


def accuracy_text(update: MonitorUpdate | None) -> str:
    """Return the drift monitor's estimate after a run as a line ("" without a monitor)."""
    if update is None:
        return ""
    line = (
        f"\n  estimated TCP error {update.tcp_error_m * 1e3:.4f} mm "
        f"+- {update.tcp_error_std_m * 1e3:.4f} mm over the working volume"
    )
    if update.update.knock_suspected:
        line += f"; a knock is suspected (NIS {update.update.nis:.3g}): calibration requested"
    return line


def check_text(outcome: CheckOutcome) -> str:
    """Return what a check measured, and the monitor's estimate after it."""
    import numpy as np

    if not len(outcome.residuals_m):
        return f"run {outcome.run}: no check contact recorded ({outcome.failed_poses} poses failed)"
    return (
        f"run {outcome.run}: {len(outcome.residuals_m)} check contacts with version "
        f"{outcome.version}: distance from the plates RMS {outcome.rms_m * 1e3:.4f} mm, "
        f"largest {np.max(np.abs(outcome.residuals_m)) * 1e3:.4f} mm; "
        f"{outcome.cell_time_s:.1f} s of cell time"
    ) + accuracy_text(outcome.accuracy)


def calibration_text(outcome: CalibrationOutcome) -> str:
    """Return the run's end, the candidate, its offsets with std, and each gate."""
    v, result = outcome.candidate, outcome.result
    lines = [
        f"run {outcome.run}: {outcome.state.value}: {outcome.reason}",
        f"  version {v.version} ({v.state.value}, hash {v.hash[:12]}) from "
        f"{outcome.contacts} contacts ({outcome.held_out} held out), "
        f"{outcome.cell_time_s:.1f} s of cell time",
    ]
    for j in range(6):
        std = "not identifiable" if not result.identifiable[j] else f"+- {result.std[j] * 1e3:.4f}"
        lines.append(f"  q{j + 1}  {result.offsets[j] * 1e3:+9.4f} mrad  {std}")
    for gate in outcome.gates.gates:
        lines.append(f"  gate {gate.name:<12} {'pass' if gate.passed else 'FAIL'}: {gate.reason}")
    return "\n".join(lines) + accuracy_text(outcome.accuracy)


def not_activated(outcome: CalibrationOutcome) -> str:
    """Return the stderr line of a calibration whose candidate was parked or rejected."""
    from service.store.models import VersionState

    v, gate = outcome.candidate, outcome.gates.deciding
    by = "" if gate is None else f" by the {gate.name} gate"
    line = f"version {v.version} {v.state.value}{by}; the active version stays as it was"
    if v.state == VersionState.PARKED:
        line += f"; to use it: zerocal robot activate {outcome.robot} {v.version} --reason TEXT"
    return line


def version_row(v: VersionRecord) -> dict[str, object]:
    """Return a version as a flat row (the CSV of ``robot versions``)."""
    import numpy as np

    std = v.std if v.std is not None else np.full(6, np.nan)
    row: dict[str, object] = {
        "version": v.version,
        "state": v.state.value,
        "level": v.model.level,
        "active": v.active,
        "hash": v.hash,
        "created_at": v.created_at.isoformat(),
        "run": v.run,
    }
    row.update({f"o{j + 1}": float(v.offsets[j]) for j in range(6)})
    row.update(
        {f"std{j + 1}": None if not np.isfinite(std[j]) else float(std[j]) for j in range(6)}
    )
    return row


def versions_text(listed: Sequence[VersionRecord]) -> str:
    """Return one line per version: state, level, short hash, run, offsets and std in mrad."""
    lines = [
        f"{'version':>7}  {'state':<10}  {'level':<9}  {'hash':<12}  {'run':>5}  "
        f"{'created_at':<32}  offsets [mrad]  (std)"
    ]
    for v in listed:
        std = "" if v.std is None else "  (" + _std_mrad(v.std) + ")"
        marker = "*" if v.active else " "
        lines.append(
            f"{v.version:>6}{marker}  {v.state.value:<10}  {v.model.level:<9}  {v.hash[:12]}  "
            f"{'' if v.run is None else v.run:>5}  {v.created_at.isoformat():<32}  "
            f"{_mrad(v.offsets)}{std}"
        )
    return "\n".join(lines)


def _std_mrad(std: np.ndarray) -> str:
    import numpy as np

    return " ".join("n/a" if not np.isfinite(s) else f"{s * 1e3:.3f}" for s in std)


def events_text(events: Sequence[EventRecord]) -> str:
    """Return the audit trail, one event a line."""
    lines = ["events:"]
    for e in events:
        lines.append(
            f"  {e.at.isoformat()}  v{e.version:<4} {e.kind.value:<9} by {e.who}: {e.reason}"
        )
    return "\n".join(lines)


def _cell(value: Any, *, exact: bool = True) -> str:
    """Return a table cell: floats exact (``repr``, for CSV) or to 6 digits (text tables)."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, float):
        return repr(value) if exact else f"{value:.6g}"
    return str(value)


def show_table(
    console: Console,
    args: argparse.Namespace,
    doc: dict[str, object],
    rows: Sequence[dict[str, object]],
    columns: Sequence[str],
) -> None:
    """Print ``doc`` as JSON (``--json``), ``rows`` as CSV (``--csv``) or as aligned text."""
    if getattr(args, "json", False):
        console.json(doc)
        return
    if getattr(args, "csv", False):
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in columns])
        console.result(out.getvalue().rstrip("\n"))
        return
    if not rows:
        console.result("(none)")
        return
    cells = [[_cell(row.get(c), exact=False) for c in columns] for row in rows]
    widths = [max(len(c), *(len(r[k]) for r in cells)) for k, c in enumerate(columns)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in cells]
    console.result("\n".join(lines))
