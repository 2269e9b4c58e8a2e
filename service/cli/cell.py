"""``zerocal probe|calibrate``: the commands that drive a cell, with their options and output.

The cell is the MuJoCo emulated one (``--cell sim``); the poses are designed,
random (``--random``) or read from ``zerocal plan`` (``--poses``). The work is
in :mod:`service.commands.cell`, imported when a command runs.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from service.cli.console import Console
from service.cli.files import format_model, format_verdict, trusted
from service.cli.options import (
    MAX_CELL_CONTACTS,
    AddCommand,
    count,
    json_option,
    model_option,
    output_option,
    parent,
    seed_option,
    setup_option,
    true_offsets_option,
)
from service.commands.cell_defaults import TRUE_OFFSETS_RAD

if TYPE_CHECKING:
    from service.commands.cell import CalibrateOutcome, ProbeOutcome


def _cell(default_count: int) -> argparse.ArgumentParser:
    options = parent()
    options.add_argument(
        "--cell",
        choices=("sim",),
        default="sim",
        help="the cell to drive: sim is the MuJoCo emulated cell (a real UR arm is driven "
        "through the service's UR driver, not from this command)",
    )
    options.add_argument(
        "-n",
        "--count",
        type=count(MAX_CELL_CONTACTS),
        default=default_count,
        help=f"number of contact poses (at most {MAX_CELL_CONTACTS})",
    )
    choice = options.add_mutually_exclusive_group()
    choice.add_argument(
        "--poses", type=Path, metavar="FILE", help="poses from zerocal plan (default: design them)"
    )
    choice.add_argument(
        "--random", action="store_true", help="random poses instead of designed ones"
    )
    return options


def _true_offsets() -> argparse.ArgumentParser:
    return true_offsets_option(_offsets_text(TRUE_OFFSETS_RAD), "the emulated arm's hidden offsets")


def _offsets_text(values: Sequence[float]) -> str:
    return ",".join(f"{v:g}" for v in values)


# ``zerocal probe``


def add_probe_command(command: AddCommand) -> None:
    """Add ``zerocal probe``."""
    command(
        "probe",
        "probe the cell and write the contacts",
        setup_option(),
        _cell(30),
        _true_offsets(),
        seed_option(0),
        output_option("contacts CSV"),
        json_option(),
        handler=_probe,
    )


def _probe(args: argparse.Namespace, console: Console) -> bool:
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
    console.show(args.json, outcome.to_json(), format_probe(outcome))
    return True


def format_probe(outcome: ProbeOutcome) -> str:
    """Return the summary of a probing run: contacts written, failed poses and why."""
    import numpy as np

    result = outcome.result
    lines = [
        f"wrote {len(result)} contacts to {outcome.output}; "
        f"{len(result.failures)} poses failed; "
        f"cell time {np.nansum(result.cell_time):.1f} s "
        f"({np.nanmean(result.cell_time):.2f} s per contact)"
    ]
    lines += [f"  pose {failure.pose_index}: {failure.error}" for failure in result.failures]
    if outcome.skipped_summary:  # asked for more than the cell could reach: say so
        lines.append(outcome.skipped_summary)
    return "\n".join(lines)


# ``zerocal calibrate``


def add_calibrate_command(command: AddCommand) -> None:
    """Add ``zerocal calibrate``."""
    command(
        "calibrate",
        "plan, probe and solve on the cell end to end",
        setup_option(),
        _cell(40),
        _true_offsets(),
        model_option(),
        seed_option(0),
        json_option(),
        handler=_calibrate,
    )


def _calibrate(args: argparse.Namespace, console: Console) -> bool:
    from service.commands import cell

    outcome = cell.calibrate_sim(
        args.setup,
        n=args.count,
        seed=args.seed,
        poses_path=args.poses,
        design=not args.random,
        true_offsets=args.true_offsets,
        model=args.model,
        max_tcp_error_m=args.max_tcp_error,
        progress=console.progress.probing,
    )
    console.show(args.json, outcome.to_json(), format_calibration(outcome))
    return trusted(console, outcome.calibration, exported=False)


def format_calibration(outcome: CalibrateOutcome) -> str:
    """Return the end-to-end report: estimate beside the hidden truth, TCP error."""
    import numpy as np

    result, truth = outcome.calibration, outcome.true_offsets
    lines = [
        f"{'joint':>5} {'identified [rad]':>17} {'true [rad]':>11} {'error [rad]':>12} "
        f"{'std [rad]':>10}"
    ]
    for j in range(6):
        ok = bool(result.identifiable[j])
        err = f"{result.offsets[j] - truth[j]:12.2e}" if ok else f"{'held':>12}"
        std = f"{result.std[j]:10.2e}" if ok else f"{'-':>10}"
        lines.append(f"{j + 1:>5} {result.offsets[j]:17.6f} {truth[j]:11.6f} {err} {std}")
    probe = outcome.probe.result
    lines += [
        "",
        f"contacts: {len(probe)} ({len(probe.failures)} poses failed), "
        f"cell time {np.nansum(probe.cell_time):.1f} s, "
        f"emulation {outcome.probe.wall_s:.1f} s wall",
        f"residual RMS: {result.residual_rms_m * 1e6:.2f} um, outliers: "
        f"{result.outliers.tolist() or 'none'}",
        f"TCP error over the workspace: {outcome.tcp_error_before_m * 1e3:.3f} mm RMS before, "
        f"{outcome.tcp_error_after_m * 1e3:.4f} mm after",
        *format_model(result),
    ]
    if outcome.probe.skipped_summary:
        lines.append(outcome.probe.skipped_summary)
    lines += [f"note: {reason}" for reason in result.reasons]
    lines += format_verdict(result)
    return "\n".join(lines)
