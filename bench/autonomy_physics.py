"""The autonomy bench's physics subset: a shift through the real daemon, store and MuJoCo arm.

:func:`physics_outcome` runs one of :mod:`bench.autonomy`'s shifts through
:func:`service.demo.shift.run_shift` (the fast emulation's cell and robot
settings, the bench's risk) and adds up what it did as the fast emulation's
:class:`bench.autonomy_report.Outcome`, so the two rows compare.
"""

from __future__ import annotations

import tempfile
import time
from datetime import datetime
from pathlib import Path

from bench.autonomy_emulation import EXAMPLE, Cell, Shift
from bench.autonomy_report import Outcome

__all__ = ["physics_outcome"]


def physics_outcome(shift: Shift, cell: Cell, threshold_m: float) -> Outcome:
    """Return this policy's outcome on ``shift`` in full physics (a robot's first shift)."""
    from service.demo.shift import ShiftSpec, run_shift  # MuJoCo and the store: imported when run

    spec = ShiftSpec(
        seed=shift.seed,
        start=shift.start,
        hours=(shift.end - shift.start).total_seconds() / 3600.0,
        jobs=shift.plan.jobs,
        drift=shift.drift,
        setup=EXAMPLE,  # the fast emulation's cell and robot settings
        robot_config=None,
        threshold_m=threshold_m,
        risk=cell.scheduler.risk,  # --risk's, as the fast emulation's row
    )
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as directory:
        result = run_shift(spec, Path(directory))
    calm = not shift.drift.knocks
    held = [r for kind in ("check", "calibration") for r in result.runs_of(kind)]
    return Outcome(
        production_s=result.production_s,
        out_of_tolerance_s=result.out_of_tolerance_s,
        calm_production_s=result.production_s if calm else 0.0,
        calm_out_of_tolerance_s=result.out_of_tolerance_s if calm else 0.0,
        calibrations=result.calibrations,
        checks=result.checks,
        cell_time_s=result.cell_time_s,
        robot_s=sum(_held_s(r) for r in held),
        overlaps=result.overlaps,
        wall_s=time.perf_counter() - started,
    )


def _held_s(run: dict[str, object]) -> float:
    """Return how long a stored run (its JSON) held the robot [s]."""
    start, end = run.get("started_at"), run.get("ended_at")
    if not isinstance(start, str) or not isinstance(end, str):
        return 0.0
    return (datetime.fromisoformat(end) - datetime.fromisoformat(start)).total_seconds()
