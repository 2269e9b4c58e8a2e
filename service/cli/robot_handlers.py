"""``zerocal robot ...``: the robot commands' handlers (their options: :mod:`service.cli.robot`).

Thin: each handler parses nothing itself, calls one typed function of
:mod:`service.commands.robot` or :mod:`service.commands.robot_versions`, and
prints its records as text, one JSON object (``--json``) or CSV (``--csv``,
for history, runs and versions).
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable

from service.cli import robot_format as fmt
from service.cli.console import Console
from service.commands import robot as commands
from service.commands import robot_versions as versions
from service.commands import schedule as schedule_commands
from service.runs import context


def robot(args: argparse.Namespace, console: Console) -> int:
    """Run ``zerocal robot SUBCOMMAND``."""
    with context.open_store(args.database_url, environ=os.environ, config={}) as store:
        return _HANDLERS[args.robot_command](store, args, console)


def _add(store: context.Store, args: argparse.Namespace, console: Console) -> int:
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
    console.show(args.json, fmt.robot_json(record), fmt.robot_added(record))
    return 0


def _list(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    records = commands.robot_list(store)
    console.show(
        args.json, {"robots": [fmt.robot_json(r) for r in records]}, fmt.robot_table(records)
    )
    return 0


def _show(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    detail = commands.robot_show(store, args.name)
    console.show(args.json, fmt.detail_json(detail), fmt.detail_text(detail))
    return 0


def _check(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    outcome = commands.robot_check(store, args.name, n=args.count, who=args.who)
    console.show(args.json, outcome.to_json(), fmt.check_text(outcome))
    return 0


def _calibrate(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    outcome = commands.robot_calibrate(
        store, args.name, reason=args.reason, who=args.who, budget_s=args.budget
    )
    console.show(args.json, outcome.to_json(), fmt.calibration_text(outcome))
    if outcome.activated:
        return 0
    console.error("not activated", fmt.not_activated(outcome))
    return 9  # Exit.NOT_TRUSTWORTHY: parked or rejected, see the gates


def _force(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    run = commands.robot_force(store, args.name, reason=args.reason, who=args.who)
    console.show(
        args.json,
        run.to_json(),
        f"run {run.id}: calibration of {run.robot} planned; the scheduler serves it "
        "in the next idle window that fits",
    )
    return 0


def _history(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    listing = commands.robot_history(
        store, args.name, since=args.since, until=args.until, every=args.every
    )
    fmt.show_table(console, args, listing.to_json(), listing.rows(), listing.columns())
    return 0


def _runs(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    runs = commands.robot_runs(store, args.name, limit=args.limit)
    docs = [r.to_json() for r in runs]
    fmt.show_table(console, args, {"robot": args.name, "runs": docs}, docs, fmt.RUN_COLUMNS)
    return 0


def _versions(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    listing = versions.robot_versions(store, args.name)
    if args.json:  # a list of versions, each with its events
        console.json(versions.versions_json(listing))
        return 0
    if args.csv:
        fmt.show_table(
            console, args, {}, [fmt.version_row(v) for v in listing.versions], fmt.VERSION_COLUMNS
        )
        return 0
    console.result(fmt.versions_text(listing.versions) + "\n" + fmt.events_text(listing.events))
    return 0


def _activate(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    record = versions.robot_activate(
        store, args.name, args.version, reason=args.reason, who=args.who
    )
    console.show(
        args.json,
        versions.version_json(record),
        f"{record.robot}: version {record.version} active (hash {record.hash[:12]})",
    )
    return 0


def _rollback(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    record = versions.robot_rollback(store, args.name, reason=args.reason, who=args.who)
    console.show(
        args.json,
        versions.version_json(record),
        f"{record.robot}: rolled back to version {record.version} (hash {record.hash[:12]})",
    )
    return 0


def _export(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    outcome = versions.robot_export(
        store, args.name, version=args.version, urdf=args.urdf, json_path=args.json_file
    )
    text = f"{args.name}: version {outcome.version.version} written to " + ", ".join(
        str(p) for p in outcome.written
    )
    console.show(args.json_file is not None, outcome.to_json(), text)
    return 0


def _knock(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    state = commands.robot_knock(store, args.name, args.delta)
    console.show(
        args.json,
        fmt.arm_json(state),
        f"{args.name}: emulated arm knocked at t = {state.emulated_time_s:.0f} s",
    )
    return 0


def _plan(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    stored = schedule_commands.robot_plan(store, args.name, args.path)
    windows = len(stored.windows)
    console.show(
        args.json,
        stored.to_json(),
        f"{args.name}: plan {stored.plan_id} stored, {len(stored.plan.jobs)} jobs, "
        f"{windows} idle windows",
    )
    return 0


def _jobs(store: context.Store, args: argparse.Namespace, console: Console) -> int:
    found = schedule_commands.robot_jobs(
        store, args.name, suspect=args.suspect, threshold_m=args.threshold * 1e-3
    )
    docs = [j.to_json() for j in found]
    columns = ("job", "start", "end", "version", "error_bound_m", "suspect")
    fmt.show_table(console, args, {"robot": args.name, "jobs": docs}, docs, columns)
    return 0


_HANDLERS: dict[str, Callable[[context.Store, argparse.Namespace, Console], int]] = {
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
