"""An emulated production shift run by the whole service on an accelerated clock.

The demo (``zerocal demo``) and the autonomy benchmark's physics runs share
this: a SQLite store in a folder, one robot on the MuJoCo emulated arm with
drifting true offsets (:class:`sim.drift.DriftConfig`: warm-up, walk,
knocks), the cell controller's production plan, and the real
:class:`service.daemon.loop.Daemon` (monitor, scheduler, operations, deadline
guard) ticking every ``tick_s`` of emulated time.

The clock (:class:`ShiftClock`) is the emulated arm's: while a run moves the
arm, ``now`` follows the emulator's time (contact by contact, so the guard
sees the real overrun); between runs it jumps from tick to tick. A shift of
8 hours takes a few minutes of wall time.

Before the shift the arm is commissioned: added ``COMMISSION_S`` before the
start and calibrated once (an operator's run), as a cell is after set-up; the
drift's times are counted from the shift's start. What the service never
reads, the truth, is kept beside it for the report: the true offsets on a
grid, the active version's, the true TCP error over the working volume
(:func:`monitors.accuracy.tcp_error` of ``true - active`` with no
uncertainty), and the estimate the service held at each tick.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from calibration.errors import InputError
from calibration.identify.problem import N_OFFSETS
from monitors.accuracy import cell_metric, tcp_error
from monitors.drift import READABLE, DriftFilter
from service.commands.robot import robot_add, robot_runs
from service.commands.robot_versions import robot_versions, versions_json
from service.commands.schedule import robot_plan
from service.config.settings import RobotPolicy, ServiceConfig
from service.daemon.loop import Daemon
from service.drivers.connect import load_stored_setup
from service.drivers.emulated import drift_from_json, replace_drift
from service.runs.context import Store, open_store
from service.runs.journal import Request
from service.scheduling.plan import Job, Plan
from service.store import history, registry, schedule, traceability
from service.store.models import EmulatedArm, EventKind, Requester
from sim.drift import DriftConfig, Knock, offsets_at

SOURCE = "shift"
ROBOT = "cell1"
COMMISSION_S = 900.0  # the arm is added and calibrated this long before the shift [s]
TICK_S = 60.0  # the daemon's tick [s of emulated time]
TRUTH_STEP_S = 10.0  # grid of the true error [s]
Progress = Callable[[float], None]  # the share of the shift done, 0..1


def demo_data(name: str) -> Path:
    """Return the path of an embedded demo file (``cell.toml``, ``robot.toml``)."""
    return Path(str(resources.files("service.demo").joinpath("data", name)))


class ShiftClock:
    """The shift's clock: the emulated arm's time while a run moves it, set between runs.

    Pass :meth:`attach` as the daemon's ``arm_hook``: from then on ``now`` is
    the time the clock had plus the arm's elapsed emulated time. :meth:`settle`
    fixes it there (the run is over); :meth:`advance_to` moves it on.
    """

    def __init__(self, start: datetime) -> None:
        if start.tzinfo is None:
            raise InputError(SOURCE, "the shift's start must be an aware time")
        self._base = start
        self._arm: Any = None
        self._arm_t0 = 0.0

    def __call__(self) -> datetime:
        """Return the shift's time now (aware UTC)."""
        if self._arm is None:
            return self._base
        return self._base + timedelta(seconds=float(self._arm.time()) - self._arm_t0)

    def attach(self, arm: Any) -> None:
        """Follow ``arm``'s emulated time (an :class:`sim.emulator.Emulator`) from now on."""
        self._base = self()
        self._arm, self._arm_t0 = arm, float(arm.time())

    def settle(self) -> None:
        """Stop following the arm; the clock stays where the arm left it."""
        self._base, self._arm = self(), None

    def advance_to(self, moment: datetime) -> None:
        """Move the clock on to ``moment`` (never back)."""
        self.settle()
        self._base = max(self._base, moment)


@dataclass(frozen=True, kw_only=True)
class ShiftSpec:
    """One shift: its start (aware UTC), length, jobs, the arm's drift and the policy.

    ``drift``'s times (warm-up start, knocks) are seconds from ``start``;
    ``setup`` is the cell's TOML file (its ``[sim]`` table the arm's realism).
    """

    seed: int
    start: datetime
    hours: float
    jobs: tuple[Job, ...]
    drift: DriftConfig
    setup: Path = field(default_factory=lambda: demo_data("cell.toml"))
    # the robot's settings (``robot add --config``); None: the defaults
    robot_config: Path | None = field(default_factory=lambda: demo_data("robot.toml"))
    threshold_m: float = 5e-4
    risk: float = 0.05

    def __post_init__(self) -> None:
        if self.start.tzinfo is None:
            raise InputError(SOURCE, "the shift's start must be an aware time")
        if not 0 < self.hours <= 24 * 7:
            raise InputError(SOURCE, f"a shift lasts (0, 168] hours, got {self.hours!r}")
        for job in self.jobs:
            if job.start < self.start or job.end > self.end:
                raise InputError(SOURCE, f"job {job.id!r} is outside the shift")

    @property
    def end(self) -> datetime:
        """Return the shift's end."""
        return self.start + timedelta(hours=self.hours)

    def plan(self, robot: str = ROBOT) -> Plan:
        """Return the shift's production plan for ``robot``."""
        return Plan(robot=robot, horizon_start=self.start, horizon_end=self.end, jobs=self.jobs)


@dataclass(frozen=True, kw_only=True)
class Sample:
    """The service's estimate at a tick beside the truth [m]."""

    t: datetime
    estimate_m: float
    estimate_std_m: float
    true_m: float
    version: int


@dataclass(frozen=True, kw_only=True)
class ShiftResult:
    """What happened in a shift: the store's records and the truth beside them."""

    spec: ShiftSpec
    directory: Path
    samples: list[Sample]
    truth_t: list[datetime]  # the truth grid
    truth_m: np.ndarray  # (n,) true TCP error on the grid [m]
    runs: list[dict[str, Any]]  # the store's runs (RunRecord.to_json)
    versions: list[dict[str, Any]]
    jobs: list[dict[str, Any]]  # with their traceability
    suspect: list[dict[str, Any]]
    alerts: list[dict[str, Any]]
    knocks: list[tuple[datetime, tuple[float, ...]]]
    production_s: float
    out_of_tolerance_s: float
    cell_time_s: float
    overlaps: int
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def runs_of(self, kind: str, *, in_shift: bool = True) -> list[dict[str, Any]]:
        """Return the runs of ``kind`` (those started in the shift, unless ``in_shift`` is off)."""
        return [
            r
            for r in self.runs
            if r["kind"] == kind
            and r["started_at"] is not None
            and (not in_shift or datetime.fromisoformat(r["started_at"]) >= self.spec.start)
        ]

    @property
    def calibrations(self) -> int:
        """Return the calibrations run in the shift (commissioning excluded)."""
        return len(self.runs_of("calibration"))

    @property
    def checks(self) -> int:
        """Return the checks run in the shift."""
        return len(self.runs_of("check"))

    @property
    def out_of_tolerance_fraction(self) -> float:
        """Return the share of production time with the true error over the threshold."""
        return self.out_of_tolerance_s / self.production_s if self.production_s > 0 else 0.0


def generated_jobs(seed: int, start: datetime, hours: float) -> tuple[Job, ...]:
    """Return a seeded shift of production jobs: 25-70 min each, with gaps between.

    Gaps: most are a changeover of 2-6 min, some 8-15 min, about one in ten a
    break of 25-35 min; the first job starts within 10 min of the start and
    the last ends before the end.
    """
    rng = np.random.default_rng([seed, 0x5417])
    end = start + timedelta(hours=hours)
    jobs: list[Job] = []
    t = start + timedelta(minutes=float(rng.uniform(0.0, 10.0)))
    while True:
        length = timedelta(minutes=float(rng.uniform(25.0, 70.0)))
        if t + length > end:
            break
        jobs.append(Job(id=f"J{len(jobs) + 1:03d}", start=t, end=t + length))
        kind = rng.uniform()
        gap = (2.0, 6.0) if kind < 0.6 else (8.0, 15.0) if kind < 0.9 else (25.0, 35.0)
        t = t + length + timedelta(minutes=float(rng.uniform(*gap)))
    return tuple(jobs)


def run_shift(spec: ShiftSpec, directory: Path, *, progress: Progress | None = None) -> ShiftResult:
    """Run ``spec``'s shift with the whole service in ``directory`` (a new ``zerocal.db``)."""
    directory.mkdir(parents=True, exist_ok=True)
    database = directory / "zerocal.db"
    if database.exists():
        raise InputError(SOURCE, f"{database} exists: a shift starts from an empty store")
    added = spec.start - timedelta(seconds=COMMISSION_S)
    clock = ShiftClock(added)
    config = ServiceConfig(
        tick_s=TICK_S,
        robots={ROBOT: RobotPolicy(threshold_m=spec.threshold_m, risk=spec.risk)},
    )
    with open_store(f"sqlite:///{database}", environ={}, config={}, clock=clock) as store:
        robot_add(
            store, ROBOT, setup=spec.setup, driver="sim", who="demo", config_path=spec.robot_config
        )
        with store.sessions.begin() as session:
            replace_drift(session, registry.robot_row(session, ROBOT), _from_add(spec.drift))
        daemon = Daemon(store, config, clock=clock, arm_hook=clock.attach)
        daemon.operations.run_calibration(
            ROBOT, request=Request(Requester.OPERATOR, "demo", "commissioning")
        )
        clock.settle()
        plan_path = directory / "plan.json"
        plan_path.write_text(_json(spec.plan().to_json()), encoding="utf-8")
        robot_plan(store, ROBOT, plan_path)
        samples = _serve_shift(store, daemon, clock, spec, progress)
        return _result(store, spec, directory, samples)


def _serve_shift(
    store: Store, daemon: Daemon, clock: ShiftClock, spec: ShiftSpec, progress: Progress | None
) -> list[Sample]:
    """Tick the daemon through the shift; return the estimate at every tick."""
    setup = load_stored_setup(_robot_row(store))
    metric = cell_metric(setup, np.random.default_rng(0))
    samples = []
    t = spec.start
    span = (spec.end - spec.start).total_seconds()
    while t < spec.end:
        clock.advance_to(t)
        daemon.tick()
        clock.settle()
        samples.append(_sample(store, clock(), metric))
        t = max(t + timedelta(seconds=TICK_S), clock())
        if progress is not None:
            progress(min((t - spec.start).total_seconds() / span, 1.0))
    return samples


def _sample(store: Store, now: datetime, metric: np.ndarray) -> Sample:
    """Return the service's estimate at ``now`` (its filter predicted) beside the truth."""
    with store.sessions() as session:
        row = registry.robot_row(session, ROBOT)
        latest = history.latest_estimate(session, row.id)
        active = registry.active_version(session, ROBOT)
        arm = session.get_one(EmulatedArm, row.id)
        drift, origin = drift_from_json(arm.drift), _emulated(arm, now)
    assert latest is not None and latest.state_version in READABLE  # commissioned: estimated
    filt = DriftFilter.from_state_dict(latest.filter_state or {})
    x, p = filt.predicted(max(now, filt.time))
    estimate = tcp_error(x[:N_OFFSETS], p[:N_OFFSETS, :N_OFFSETS], metric)
    truth = offsets_at(drift, origin) - active.offsets
    true = tcp_error(truth, np.zeros((N_OFFSETS, N_OFFSETS)), metric)
    return Sample(
        t=now,
        estimate_m=estimate.rms_m,
        estimate_std_m=estimate.std_m,
        true_m=true.rms_m,
        version=active.version,
    )


def _emulated(arm: EmulatedArm, now: datetime) -> float:
    return float(arm.emulated_time_s) + (now - arm.saved_at).total_seconds()


def _result(store: Store, spec: ShiftSpec, directory: Path, samples: list[Sample]) -> ShiftResult:
    """Collect the store's records and the truth over the shift."""
    runs: list[dict[str, Any]] = [r.to_json() for r in robot_runs(store, ROBOT)]
    versions: list[dict[str, Any]] = versions_json(robot_versions(store, ROBOT))
    with store.sessions() as session:
        jobs = [j.to_json() for j in traceability.jobs(session, ROBOT)]
        suspect = [j.to_json() for j in traceability.suspect_jobs(session, ROBOT, spec.threshold_m)]
        alerts = [
            {
                "time": a.at.isoformat(),
                "kind": a.kind,
                "reason": a.reason,
                "run": a.run_id,
                "cleared": None if a.cleared_at is None else a.cleared_at.isoformat(),
            }
            for a in schedule.alerts(session, ROBOT, standing=False)
        ]
        row = registry.robot_row(session, ROBOT)
        arm = session.get_one(EmulatedArm, row.id)
        drift = drift_from_json(arm.drift)
        added = arm.saved_at - timedelta(seconds=float(arm.emulated_time_s))
        setup = load_stored_setup(row)
    truth_t, truth_m = _truth(spec, drift, added, versions, setup)
    production = sum((j.end - j.start).total_seconds() for j in spec.jobs)
    return ShiftResult(
        spec=spec,
        directory=directory,
        samples=samples,
        truth_t=truth_t,
        truth_m=truth_m,
        runs=runs,
        versions=versions,
        jobs=jobs,
        suspect=suspect,
        alerts=alerts,
        knocks=[(added + timedelta(seconds=k.time), k.delta) for k in drift.knocks],
        production_s=production,
        out_of_tolerance_s=_out_of_tolerance(spec, truth_t, truth_m),
        cell_time_s=sum(r["cell_time_s"] or 0.0 for r in runs if _started_in(r, spec.start)),
        overlaps=_overlaps(runs, spec.jobs),
    )


def _truth(
    spec: ShiftSpec,
    drift: DriftConfig,
    added: datetime,
    versions: list[dict[str, Any]],
    setup: Any,
) -> tuple[list[datetime], np.ndarray]:
    """Return the true TCP error on a grid over the shift [m], under the version then active."""
    span = (spec.end - spec.start).total_seconds()
    seconds = np.arange(0.0, span + TRUTH_STEP_S / 2, TRUTH_STEP_S)
    times = [spec.start + timedelta(seconds=float(s)) for s in seconds]
    emulated = seconds + (spec.start - added).total_seconds()
    true = np.atleast_2d(offsets_at(drift, emulated))
    active = _active_offsets(versions, times)
    metric = cell_metric(setup, np.random.default_rng(0))
    error = true - active
    return times, np.sqrt(np.einsum("ni,ij,nj->n", error, metric, error))


def _active_offsets(versions: list[dict[str, Any]], times: list[datetime]) -> np.ndarray:
    """Return the offsets (n, 6) of the version active at each of ``times`` (from its events)."""
    changes = []
    offsets = {int(v["version"]): np.asarray(v["offsets"], dtype=float) for v in versions}
    for version in versions:
        for event in version["events"]:
            if event["kind"] in (EventKind.ACTIVATE, EventKind.ROLLBACK):
                changes.append((datetime.fromisoformat(event["at"]), int(version["version"])))
    changes.sort()
    out = np.zeros((len(times), N_OFFSETS))
    k, current = 0, 0
    for i, t in enumerate(times):
        while k < len(changes) and changes[k][0] <= t:
            current = changes[k][1]
            k += 1
        out[i] = offsets.get(current, np.zeros(N_OFFSETS))
    return out


def _out_of_tolerance(spec: ShiftSpec, truth_t: list[datetime], truth_m: np.ndarray) -> float:
    """Return the production seconds with the true error over the threshold.

    Each grid cell ``[t, t + TRUTH_STEP_S)`` counts with its overlap with the
    jobs, when the error at its start is over.
    """
    total = 0.0
    step = timedelta(seconds=TRUTH_STEP_S)
    for t, error in zip(truth_t, truth_m, strict=True):
        if error <= spec.threshold_m:
            continue
        for job in spec.jobs:
            overlap = min(job.end, t + step, spec.end) - max(job.start, t)
            total += max(overlap.total_seconds(), 0.0)
    return total


def _overlaps(runs: list[dict[str, Any]], jobs: tuple[Job, ...]) -> int:
    """Return how many runs overlap a planned job (each run counted once)."""
    count = 0
    for run in runs:
        if run["started_at"] is None or run["ended_at"] is None:
            continue
        start = datetime.fromisoformat(run["started_at"])
        end = datetime.fromisoformat(run["ended_at"])
        if any(start < j.end and j.start < end for j in jobs):
            count += 1
    return count


def _started_in(run: dict[str, Any], start: datetime) -> bool:
    return run["started_at"] is not None and datetime.fromisoformat(run["started_at"]) >= start


def _from_add(drift: DriftConfig) -> DriftConfig:
    """Return ``drift`` with its times counted from the arm's addition, not the shift's start."""
    return replace(
        drift,
        warmup_start=drift.warmup_start + COMMISSION_S,
        knocks=tuple(Knock(k.time + COMMISSION_S, k.delta) for k in drift.knocks),
    )


def _robot_row(store: Store) -> Any:
    with store.sessions() as session:
        return registry.robot_row(session, ROBOT)


def _json(doc: dict[str, object]) -> str:
    return json.dumps(doc, indent=2) + "\n"
