"""The fast contact emulation of bench/autonomy.py: the cell, random shifts, an emulated robot.

The cell is the example cell (examples/cell.toml) with the robot's default
settings (:class:`service.config.robot.RobotConfig`: 5-contact checks, 40-contact
calibrations, noise ``q_std`` 1.2e-5 rad, ``p_std`` 5e-6 m).

A contact at pose ``q`` reads the residual ``-row(q) . e_true + N(0, var)``:
``row`` its plane-Jacobian offset row (``Problem.at_poses(...).nominal()``),
``var`` the noise model's variance of that row (``NoiseModel.variances``),
``e_true = true offsets - active offsets`` with the true offsets from
:func:`sim.drift.offsets_at`. A check makes the robot's 5 check poses
(:func:`service.runs.policy_view.design_check_poses`, those the operations store)
and updates the drift filter with them (``DriftFilter.update_contacts``), as
service.runs.monitor does; a flagged knock asks for a calibration (a
:class:`~service.scheduling.decision.ForcedRequest`, as the daemon does). A
calibration makes the 40 poses of one design (``design.select`` on a pool of
2,000 candidates, drawn once: the designs of a run differ little) and its
result is the design's predicted covariance drawn: new active = true + N(0,
design covariance); the filter restarts from that covariance (as the monitor
does after an activation). The gates are not emulated: every calibration is
activated.

A run's cell time is the :class:`calibration.design.design.CellTime` estimate of its
route (the probing, as the store's ``cell_time_s``); it holds the robot that
plus the scheduler's overhead (connect, tare, solve: ``check_overhead_s``,
``calibration_overhead_s``). The measured seconds per contact the daemon
books with are the routes' (cell time / contacts), as the store keeps them.

A robot's first shift begins 16 h after its last calibration: the true
error then is a calibration's error plus 16 h of the shift's walk, the
filter that calibration's covariance propagated over 16 h with its default
walk, then a power cycle (the warm-up prior restored). Its next shifts
(:meth:`EmulatedRobot.next_shift`, 24 h after the previous shift's start)
carry what the robot is: the true error at the previous shift's end, the
warm-up gone (the arm cooled over the night), plus 16 h of the new shift's
walk; the same drift filter (its learned walk, its state) propagated over
the night and power-cycled at the start; the forced requests still
pending, the last check, the measured times, and the knocks flagged so far
(the knock hazard's history, :mod:`monitors.knock_hazard`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from calibration.design.design import CellTime, Design, candidate_pool, select
from calibration.io.setup import load_setup
from monitors.accuracy import cell_metric
from monitors.drift import DriftFilter, UpdateResult
from monitors.knock_hazard import Exposure, job_exposure
from monitors.measurement import Measurement
from service.config.robot import RobotConfig
from service.runs.policy_view import CheckInformation, check_information, design_check_poses
from service.scheduling.budget import SHIFT, Budget, replay, typical
from service.scheduling.config import SchedulerConfig
from service.scheduling.decision import ForcedRequest
from service.scheduling.durations import expected_durations, seconds_per_contact
from service.scheduling.plan import Job, Plan, Window, idle_windows
from sim.drift import DriftConfig, Knock, offsets_at

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
GRID_S = 30.0  # the true error is judged every 30 s of the shift
OVERNIGHT = timedelta(hours=16)  # from the last calibration to the shift's start
ROBOT_ID = 1


@dataclass(frozen=True, eq=False, kw_only=True)
class Cell:
    """The emulated cell: metric (6, 6) [m^2/rad^2], check information, one calibration design."""

    metric: np.ndarray
    check: CheckInformation
    check_time_s: float  # robot time of a check [s]
    check_contacts: int
    design: Design
    calibration_time_s: float  # robot time of a calibration [s]
    identifiable: np.ndarray
    scheduler: SchedulerConfig


def build_cell(scheduler: SchedulerConfig) -> Cell:
    """Return the example cell with its check poses and one 40-contact design."""
    setup = load_setup(EXAMPLE)
    config = RobotConfig()
    plate, q = design_check_poses(setup, ROBOT_ID, config.check_contacts, config.contact_sigma_m)
    pool = candidate_pool(setup, 2000, np.random.default_rng([ROBOT_ID, 1]))
    design = select(
        setup,
        pool,
        config.calibration_contacts,
        q_std=config.noise.q_std,
        p_std=config.noise.p_std,
        time_budget_s=config.calibration_budget_s,
    )
    timing = CellTime()
    return Cell(
        metric=cell_metric(setup, np.random.default_rng(0)),
        check=check_information(setup, plate, q, config.noise),
        check_time_s=timing.of(q) + scheduler.check_overhead_s,
        check_contacts=len(q),
        design=design,
        calibration_time_s=design.cell_time_s + scheduler.calibration_overhead_s,
        identifiable=design.identifiable,
        scheduler=scheduler,
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class Shift:
    """One seeded shift: its plan, drift, and the true offsets on the judging grid.

    ``grid_s`` (n,) [s] from the start, ``true`` (n, 6) [rad] there,
    ``in_job`` (n,) bool; ``initial_error`` (6,) [rad] the error at the start
    of a robot's first shift; ``overnight`` (6,) [rad] the walk of the night
    before it (in ``initial_error``; what a carried error gains).
    """

    seed: int
    plan: Plan
    windows: list[Window]
    drift: DriftConfig
    initial_error: np.ndarray
    grid_s: np.ndarray
    true: np.ndarray
    in_job: np.ndarray
    overnight: np.ndarray

    @property
    def start(self) -> datetime:
        return self.plan.horizon_start

    @property
    def end(self) -> datetime:
        return self.plan.horizon_end

    def true_at(self, t: datetime) -> np.ndarray:
        """Return the true offsets (6,) [rad] at ``t`` (relative to the shift's drift)."""
        return offsets_at(self.drift, (t - self.start).total_seconds())

    def warmed_at(self, t: datetime) -> np.ndarray:
        """Return the warm-up's part (6,) [rad] of the true offsets at ``t`` (gone overnight)."""
        calm = replace(self.drift, walk_std=0.0, knocks=())
        seconds = (t - self.start).total_seconds()
        return offsets_at(calm, seconds) - offsets_at(calm, 0.0)


def random_plan(rng: np.random.Generator, start: datetime, hours: float) -> Plan:
    """Return jobs of 20-90 min with gaps of 1-40 min, a gap at the shift's start and end."""
    end = start + timedelta(hours=hours)
    jobs, t, k = [], start + timedelta(minutes=float(rng.uniform(1, 40))), 0
    while True:
        job_end = t + timedelta(minutes=float(rng.uniform(20, 90)))
        if job_end > end - timedelta(minutes=1):
            break
        jobs.append(Job(id=f"J{k}", start=t, end=job_end))
        k += 1
        t = job_end + timedelta(minutes=float(rng.uniform(1, 40)))
    return Plan(robot="cell1", horizon_start=start, horizon_end=end, jobs=tuple(jobs))


def random_drift(rng: np.random.Generator, seed: int, hours: float) -> DriftConfig:
    """Return warm-up (plateau U(-1, 1) mrad, tau 45-80 min), walk 3e-7..3e-6, 0-2 knocks."""
    knocks = []
    for _ in range(int(rng.integers(0, 3))):
        delta = np.zeros(6)
        delta[int(rng.integers(0, 6))] = rng.choice([-1.0, 1.0]) * rng.uniform(2e-3, 8e-3)
        knocks.append(Knock(float(rng.uniform(0, hours * 3600.0)), tuple(delta.tolist())))
    return DriftConfig(
        thermal_plateau=tuple(rng.uniform(-1e-3, 1e-3, 6).tolist()),
        thermal_time_constant=float(rng.uniform(45, 80)) * 60.0,
        walk_std=float(math.exp(rng.uniform(math.log(3e-7), math.log(3e-6)))),
        knocks=tuple(sorted(knocks, key=lambda k: k.time)),
        seed=seed,
    )


def random_shift(seed: int, start: datetime, cell: Cell, hours: float = 8.0) -> Shift:
    """Return shift ``seed``: its plan, its drift, its error at the start (see the module)."""
    rng = np.random.default_rng([seed, 0xA07])
    plan = random_plan(rng, start, hours)
    drift = random_drift(rng, seed, hours)
    calibrated = rng.multivariate_normal(np.zeros(6), cell.design.covariance)
    overnight = rng.normal(0.0, drift.walk_std * math.sqrt(OVERNIGHT.total_seconds()), 6)
    grid = np.arange(0.0, hours * 3600.0 + GRID_S / 2, GRID_S)
    in_job = np.zeros(len(grid), dtype=bool)
    for job in plan.jobs:
        a, b = ((t - start).total_seconds() for t in (job.start, job.end))
        in_job |= (grid >= a) & (grid < b)
    return Shift(
        seed=seed,
        plan=plan,
        windows=idle_windows(plan),
        drift=drift,
        initial_error=calibrated + overnight,
        grid_s=grid,
        true=offsets_at(drift, grid),
        in_job=in_job,
        overnight=overnight,
    )


@dataclass(frozen=True, kw_only=True)
class RunRecord:
    """One emulated run: its kind, the interval it holds the robot, its probing time."""

    kind: str
    start: datetime
    end: datetime
    cell_time_s: float  # its route's probing time (the store's cell_time_s)


@dataclass(eq=False)
class EmulatedRobot:
    """One policy's robot, one shift at a time: active offsets, drift filter, runs (see the module).

    ``runs``, ``changes`` and ``shift`` are the current shift's; ``knocks``
    the knocks flagged since ``added`` (when the robot was put in service).
    """

    cell: Cell
    shift: Shift
    rng: np.random.Generator
    filt: DriftFilter = field(init=False)
    active: np.ndarray = field(init=False)
    changes: list[tuple[float, np.ndarray]] = field(init=False)
    runs: list[RunRecord] = field(default_factory=list)
    forced: list[ForcedRequest] = field(default_factory=list)
    last_check: datetime = field(init=False)
    measured: list[tuple[float | None, int]] = field(init=False)
    version: int = 1
    knocks: int = 0
    added: datetime = field(init=False)
    operated: list[tuple[datetime, datetime]] = field(default_factory=list)  # every shift so far
    budget_share: float | None = None  # its cell-time budget's share of job time, if any
    spent: list[tuple[str, datetime, timedelta]] = field(default_factory=list)  # every run so far
    worked: list[tuple[datetime, datetime]] = field(default_factory=list)  # every job so far

    def __post_init__(self) -> None:
        cell, shift = self.cell, self.shift
        self.active = shift.true[0] - shift.initial_error
        self.changes = [(0.0, self.active)]
        self.last_check = self.added = shift.start - OVERNIGHT
        self.filt = DriftFilter(
            cell.identifiable, self.last_check, version_id=1, covariance=cell.design.covariance
        )
        self.filt.event(shift.start, "power_cycle")
        self.measured = [(cell.design.cell_time_s, len(cell.design.poses))]
        self.operated = [(shift.start, shift.end)]
        self.worked = [(job.start, job.end) for job in shift.plan.jobs]

    def next_shift(self, shift: Shift) -> None:
        """Carry the robot over the night into ``shift`` (see the module docstring)."""
        if shift.start < self.shift.end:
            raise ValueError("the next shift must start after the current one's end")
        end = self.shift.end
        error = self.shift.true_at(end) - self.active - self.shift.warmed_at(end)
        self.shift = shift
        self.operated.append((shift.start, shift.end))
        self.worked += [(job.start, job.end) for job in shift.plan.jobs]
        self.active = shift.true[0] - (error + shift.overnight)
        self.changes = [(0.0, self.active)]
        self.runs = []
        self.filt.event(shift.start, "power_cycle")

    def exposure(self) -> Exposure:
        """Return the knock exposure the daemon would count: the plans (shifts) so far."""
        return job_exposure(self.operated, self.added, self.shift.end)

    def duration(self, kind: str) -> timedelta:
        """Return the robot time of a ``kind`` run."""
        seconds = self.cell.check_time_s if kind == "check" else self.cell.calibration_time_s
        return timedelta(seconds=seconds)

    def check(self, start: datetime) -> UpdateResult:
        """Make a check from ``start``; feed it to the filter; ask for a calibration on a knock."""
        end = start + self.duration("check")
        update = self.filt.update_contacts(end, self.contacts(end))
        if update.knock_suspected:
            self.knocks += 1
            request = ForcedRequest(
                kind="calibration", created_at=end, reason="knock", at_once=False
            )
            self.forced.append(request)
        self._ran(
            "check", start, end, self.cell.check_time_s - self.cell.scheduler.check_overhead_s
        )
        return update

    def contacts(self, t: datetime) -> Measurement:
        """Return the check poses' residuals at ``t``: ``-row . e_true + N(0, var)`` [m]."""
        e_true = self.shift.true_at(t) - self.active
        rows, var = self.cell.check.rows, self.cell.check.variances
        return Measurement(-rows @ e_true + self.rng.normal(0.0, np.sqrt(var)), rows, var)

    def calibrate(self, start: datetime) -> None:
        """Make a calibration from ``start``: new active = true + N(0, design covariance)."""
        end = start + self.duration("calibration")
        cov = self.cell.design.covariance
        self.active = self.shift.true_at(end) + self.rng.multivariate_normal(np.zeros(6), cov)
        self.changes.append(((end - self.shift.start).total_seconds(), self.active))
        self.version += 1
        self.filt.restart(end, self.version, cov)
        self.forced.clear()
        route = self.cell.calibration_time_s - self.cell.scheduler.calibration_overhead_s
        self._ran("calibration", start, end, route)

    def budget(self, now: datetime) -> Budget | None:
        """Return the robot's budget at ``now`` (None: no budget; :mod:`service.scheduling.budget`).

        Replayed over the robot's whole life from a full bucket when it was put
        in service (the daemon replays a week from a full one): what it spends
        is then at most the cap plus ``budget_share`` of its job time.
        """
        if self.budget_share is None:
            return None
        share, cap = self.budget_share, SHIFT * self.budget_share
        runs = [(start, held) for _, start, held in self.spent]
        level = replay(
            share, cap, start=self.added, level=cap, jobs=self.worked, runs=runs, until=now
        )
        estimate = expected_durations(seconds_per_contact(self.measured), self.cell.scheduler)
        return Budget(
            share=share,
            cap=cap,
            level=level,
            at=now,
            jobs=[job for job in self.worked if job[1] > now],
            expected=typical([(kind, held) for kind, _, held in self.spent[-40:]], estimate),
        )

    def _ran(self, kind: str, start: datetime, end: datetime, route_s: float) -> None:
        self.runs.append(RunRecord(kind=kind, start=start, end=end, cell_time_s=route_s))
        self.spent.append((kind, start, end - start))
        self.last_check = end
        contacts = self.cell.check_contacts if kind == "check" else len(self.cell.design.poses)
        self.measured.append((route_s, contacts))

    def true_error(self) -> np.ndarray:
        """Return the true RMS TCP error (n,) [m] on the shift's grid under the active offsets."""
        times = np.array([t for t, _ in self.changes])
        which = np.searchsorted(times, self.shift.grid_s, side="right") - 1
        active = np.array([a for _, a in self.changes])[which]
        e = self.shift.true - active
        return np.sqrt(np.einsum("ni,ij,nj->n", e, self.cell.metric, e))

    def overlaps(self) -> int:
        """Return how many runs overlap a planned job."""
        return sum(
            1
            for run in self.runs
            for job in self.shift.plan.jobs
            if run.start < job.end and job.start < run.end
        )
