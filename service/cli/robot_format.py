"""Text, JSON and CSV of the robot commands' records (what ``zerocal robot ...`` prints)."""

from __future__ import annotations

import argparse
import csv
import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from service.cli.console import Console
from service.commands.robot import RobotDetail
from service.commands.robot_versions import robot_json
from service.drivers.emulated import ArmState
from service.runs.monitor import MonitorUpdate
from service.runs.operations import CalibrationOutcome, CheckOutcome
from service.store.models import VersionState
from service.store.records import EventRecord, RobotRecord, VersionRecord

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
    v, gate = outcome.candidate, outcome.gates.deciding
    by = "" if gate is None else f" by the {gate.name} gate"
    line = f"version {v.version} {v.state.value}{by}; the active version stays as it was"
    if v.state == VersionState.PARKED:
        line += f"; to use it: zerocal robot activate {outcome.robot} {v.version} --reason TEXT"
    return line


def version_row(v: VersionRecord) -> dict[str, object]:
    """Return a version as a flat row (the CSV of ``robot versions``)."""
    std = v.std if v.std is not None else np.full(6, np.nan)
    row: dict[str, object] = {
        "version": v.version,
        "state": v.state.value,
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
    """Return one line per version: state, short hash, run, offsets and std in mrad."""
    lines = [
        f"{'version':>7}  {'state':<10}  {'hash':<12}  {'run':>5}  "
        f"{'created_at':<32}  offsets [mrad]  (std)"
    ]
    for v in listed:
        std = "" if v.std is None else "  (" + _std_mrad(v.std) + ")"
        marker = "*" if v.active else " "
        lines.append(
            f"{v.version:>6}{marker}  {v.state.value:<10}  {v.hash[:12]}  "
            f"{'' if v.run is None else v.run:>5}  {v.created_at.isoformat():<32}  "
            f"{_mrad(v.offsets)}{std}"
        )
    return "\n".join(lines)


def _std_mrad(std: np.ndarray) -> str:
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
