"""``zerocal demo``: an emulated shift served by the whole service, with its report and plot.

By default the embedded demo cell (``service/demo/data/cell.toml``: the
example cell on a realistic drifting arm, one knock) and a generated shift
of jobs; ``--setup`` replaces the cell (its ``[sim]`` and ``[sim.drift]``
tables set the arm's realism and drift, knocks included), ``--plan`` the
shift (the production plan format; times may be relative to the demo's
start, ``"+H:MM"`` or ``"+H:MM:SS"``). The folder ``-o DIR`` receives the
store (``zerocal.db``), the plan, the report (text and JSON) and the plot.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING, Any

from calibration.errors import InputError
from service.cli.console import Console
from service.cli.options import AddCommand
from service.core.files import read_json

if TYPE_CHECKING:
    from service.demo.shift import ShiftSpec
    from service.scheduling.plan import Plan

SOURCE = "demo"
DEFAULT_HOURS = 8.0
DEFAULT_OUTPUT = Path("zerocal-demo")
SHIFT_START_HOUR = 6  # the demo's shift starts at 06:00 UTC today
RELATIVE = re.compile(r"^\+(\d+):([0-5]\d)(?::([0-5]\d(?:\.\d+)?))?$")


def add_demo_command(command: AddCommand) -> None:
    """Add ``zerocal demo``."""
    parser = command(
        "demo",
        "run an emulated shift: the service watches, checks and calibrates between jobs",
        handler=demo,
    )
    parser.add_argument(
        "--setup",
        type=Path,
        metavar="CELL",
        help="the cell (TOML; its [sim] and [sim.drift] tables set the arm and its drift); "
        "default: the embedded demo cell",
    )
    parser.add_argument(
        "--robot-config",
        type=Path,
        metavar="FILE",
        help="the robot's settings (TOML, as zerocal robot add --config); default: the "
        "embedded demo robot's (its noise model fits the demo cell's realistic arm)",
    )
    parser.add_argument(
        "--plan",
        type=Path,
        metavar="FILE",
        help='the production plan (JSON; times ISO 8601 or relative, "+H:MM"); '
        "default: a generated shift",
    )
    parser.add_argument(
        "--hours", type=float, help=f"the generated shift's length (default {DEFAULT_HOURS:g})"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="the generated shift, the walk and the sensor noise"
    )
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object")
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        default=DEFAULT_OUTPUT,
        metavar="DIR",
        help="folder of the store, report and plot; it must not hold a store yet",
    )


def demo(args: argparse.Namespace, console: Console) -> bool:
    """Run ``zerocal demo``: the report on stdout, progress on stderr, files in ``-o DIR``."""
    from service.demo.report import plot, report_json, report_text
    from service.demo.shift import run_shift

    if args.seed < 0:
        raise InputError("--seed", f"must be a non-negative integer, got {args.seed}")
    spec = demo_spec(args.setup, args.plan, args.hours, args.seed, today=datetime.now(UTC))
    if args.robot_config is not None:
        spec = replace(spec, robot_config=args.robot_config)
    bar = _Bar(spec.hours)
    began = time.perf_counter()
    result = run_shift(spec, args.output, progress=bar)
    bar.done()
    result = replace(result, wall_s=time.perf_counter() - began)
    doc = report_json(result)
    text = report_text(result)
    (args.output / "report.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    (args.output / "report.txt").write_text(text, encoding="utf-8")
    figure = plot(result, args.output / "accuracy.png")
    files = f"files in {args.output}: zerocal.db, plan.json, report.txt, report.json, {figure.name}"
    console.show(args.json, doc, text + files)
    return True


def demo_spec(
    setup: Path | None, plan: Path | None, hours: float | None, seed: int, *, today: datetime
) -> ShiftSpec:
    """Return the shift to run: the cell, its drift, and the plan (given or generated)."""
    from calibration.io.setup import load_setup
    from service.commands.cell import DEFAULT_TRUE_OFFSETS
    from service.demo.shift import ShiftSpec, demo_data, generated_jobs
    from sim.config import drift_config

    setup_path = setup if setup is not None else demo_data("cell.toml")
    cell = load_setup(setup_path)
    drift = replace(drift_config(cell, DEFAULT_TRUE_OFFSETS), seed=seed)
    start = today.astimezone(UTC).replace(hour=SHIFT_START_HOUR, minute=0, second=0, microsecond=0)
    robot_config = demo_data("robot.toml")
    if plan is None:
        length = DEFAULT_HOURS if hours is None else hours
        if not 0 < length <= 24 * 7:
            raise InputError("--hours", f"a shift lasts (0, 168] hours, got {length:g}")
        jobs = generated_jobs(seed, start, length)
        return ShiftSpec(
            seed=seed,
            start=start,
            hours=length,
            jobs=jobs,
            drift=drift,
            setup=setup_path,
            robot_config=robot_config,
        )
    if hours is not None:
        raise InputError("--hours", "the plan's horizon sets the shift's length; leave --hours out")
    parsed = load_demo_plan(plan, start)
    return ShiftSpec(
        seed=seed,
        start=parsed.horizon_start,
        hours=(parsed.horizon_end - parsed.horizon_start).total_seconds() / 3600,
        jobs=parsed.jobs,
        drift=drift,
        setup=setup_path,
        robot_config=robot_config,
    )


def load_demo_plan(path: Path, start: datetime) -> Plan:
    """Return the plan in ``path`` with relative times (``"+H:MM[:SS]"``) from ``start``."""
    from service.demo.shift import ROBOT
    from service.scheduling.plan import parse_plan

    source = str(path)
    document = read_json(path, what="the plan")
    if not isinstance(document, dict):
        raise InputError(source, "a plan is a JSON object with robot, horizon and jobs")
    resolved = _relative(document, start)
    resolved["robot"] = ROBOT  # the demo's robot, whatever the plan's cell calls it
    return parse_plan(resolved, robot=ROBOT, source=source)


def _relative(value: Any, start: datetime) -> Any:
    """Return ``value`` with every relative time string replaced by its ISO UTC time."""
    if isinstance(value, dict):
        return {k: _relative(v, start) for k, v in value.items()}
    if isinstance(value, list):
        return [_relative(v, start) for v in value]
    if isinstance(value, str):
        match = RELATIVE.match(value)
        if match:
            hours, minutes, seconds = match.groups()
            offset = timedelta(
                hours=int(hours), minutes=int(minutes), seconds=float(seconds or 0.0)
            )
            return (start + offset).isoformat()
    return value


class _Bar:
    """The demo's progress on stderr: a bar on a terminal, a line every 10 % otherwise."""

    def __init__(self, hours: float) -> None:
        self.hours, self.terminal = hours, sys.stderr.isatty()
        self._shown = -1

    def __call__(self, share: float) -> None:
        percent = int(share * 100)
        if percent == self._shown or (not self.terminal and percent // 10 == self._shown // 10):
            return
        self._shown = percent
        hours = share * self.hours
        if self.terminal:
            bar = "#" * (30 * percent // 100)
            sys.stderr.write(f"\rdemo      [{bar:<30}] {percent:3d}% of the shift ({hours:.1f} h)")
        else:
            sys.stderr.write(f"demo: {percent}% of the shift ({hours:.1f} h)\n")
        sys.stderr.flush()

    def done(self) -> None:
        if self.terminal and self._shown >= 0:
            sys.stderr.write("\n")
            sys.stderr.flush()
