"""``zerocal serve``: the store, the monitor, the scheduler and the operations in one process.

At every tick (the store is the truth, so nothing is lost when the process
restarts) each robot in the store is judged by
:func:`service.scheduling.policy.decide` from its drift filter (the probability of
exceeding its threshold over time), its plan's idle windows, its forced
requests and its measured time per contact. The decision is booked in the
store; an operation whose start has come runs at once with the
:class:`~service.scheduling.deadline.DeadlineGuard` armed for its window's deadline, so
it stops safely (arm retracted, run ``aborted``) before the next job. A knock
the monitor flags raises an alert and a forced calibration. A window that
cannot hold what is needed raises an alert.

When it ticks (:meth:`Daemon.serve`, APScheduler 3.x): at the start of every
idle window and at every booked start (one-off date triggers from
:mod:`service.scheduling.triggers`, rebuilt after every tick from what the tick read),
right after every run that ended (what it measured may change the decision),
at once after a write that the API or the OPC UA server of the same process
took (:meth:`Daemon.wake`: a plan, an event, an observation, a forced
calibration, an activation), and every ``[service] tick_s`` besides. On
PostgreSQL the writes of other processes (the CLI, another ``zerocal serve``)
wake it too (:mod:`service.store.wake`); on SQLite the interval tick sees them.
Ticks never overlap: a wake-up during a tick makes that tick run once more.

SIGTERM and SIGINT stop it gracefully: the guard is armed for now, so a
running operation stops at its next contact (retracted, ``aborted``,
"stopped before job service stopping ..."), and the process exits 0.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable
from dataclasses import replace
from datetime import UTC, datetime, timedelta
from types import FrameType

from apscheduler.jobstores.memory import MemoryJobStore
from apscheduler.schedulers.base import BaseScheduler
from apscheduler.schedulers.blocking import BlockingScheduler
from apscheduler.triggers.interval import IntervalTrigger

from calibration.errors import ZerocalError
from calibration.identify.problem import N_OFFSETS
from calibration.probing.robot import Robot
from monitors.accuracy import tcp_error
from monitors.drift import READABLE, DriftFilter
from service.config.settings import RobotPolicy, ServiceConfig
from service.core.clock import Clock
from service.drivers.connect import load_stored_setup
from service.runs.context import Store
from service.runs.journal import Request, end_run_now
from service.runs.monitor import Monitor
from service.runs.operations import Operations
from service.runs.outcomes import CalibrationOutcome
from service.runs.policy_view import plan_exposure, robot_check_information, scheduling_state
from service.scheduling.budget import LOOKBACK, SHIFT, Budget, replay, typical
from service.scheduling.config import SchedulerConfig
from service.scheduling.deadline import DeadlineGuard
from service.scheduling.decision import Decision, RobotSchedulingState
from service.scheduling.durations import durations, expected_durations, seconds_per_contact
from service.scheduling.policy import decide
from service.scheduling.triggers import Wakeup, install_triggers, wakeups
from service.store import history, registry, schedule, traceability
from service.store.models import AlertKind, BookingState, Requester, Run, RunKind, RunState
from service.store.ownership import claim, owner_name, release
from service.store.wake import Listener, Poller

log = logging.getLogger("zerocal.daemon")
STOPPING = "service stopping"
WAKEUPS = "wakeups"  # the jobstore of the one-off triggers (replaced after every tick)
MAX_TICKS_AT_ONCE = 10  # ticks in a row asked for by runs and writes, then the triggers' turn


class Daemon:
    """One service process over an open store (see the module docstring)."""

    def __init__(
        self,
        store: Store,
        config: ServiceConfig,
        *,
        clock: Clock,
        arm_hook: Callable[[Robot], None] | None = None,
    ) -> None:
        """``arm_hook``: called with each run's arm once connected (the demo's clock follows it)."""
        self.store, self.config, self.clock = store, config, clock
        self.guard = DeadlineGuard(clock)
        self.monitor = Monitor(store.sessions)
        self.operations = Operations(
            store.engine,
            clock=clock,
            lease_s=config.lease_s,
            phase_hook=self.guard,
            arm_hook=arm_hook,
            monitor=self.monitor,
        )
        self.stopping = threading.Event()
        self.owner = owner_name()
        self.owned: set[str] = set()
        self.wakeups: dict[str, list[Wakeup]] = {}  # by robot: its windows' and booking's
        self._scheduler: BaseScheduler | None = None
        self._ticking = threading.Lock()
        self._again = threading.Event()  # another tick is wanted (a run ended, a write came)

    # -- the fleet ----------------------------------------------------------------
    def claim(self) -> set[str]:
        """Take or renew every robot no live process serves; return the ones this one serves."""
        with self.store.sessions() as session:
            robots = [
                (r.name, registry.robot_row(session, r.name).id) for r in registry.robots(session)
            ]
        owned = set()
        for name, robot_id in robots:
            if claim(
                self.store.engine, robot_id, self.owner, clock=self.clock, lease_s=self.lease_s
            ):
                owned.add(name)
        for name in sorted(owned - self.owned):
            log.info(
                "robot claimed", extra={"robot": name, "event": "claimed", "owner": self.owner}
            )
        for name in sorted(self.owned - owned):
            log.warning("robot lost", extra={"robot": name, "event": "lost", "owner": self.owner})
        self.owned = owned
        return owned

    @property
    def lease_s(self) -> float:
        """The fleet lease: three ticks, at least the run lock's lease."""
        return max(3 * self.config.tick_s, self.config.lease_s)

    # -- one tick ---------------------------------------------------------------
    def tick(self) -> list[Decision]:
        """Judge every robot this process serves once; run what is due. Return the decisions."""
        decisions = []
        for name in sorted(self.claim()):
            if self.stopping.is_set():
                break
            try:
                decisions.append(self._serve(name))
            except ZerocalError as exc:  # one robot's trouble must not stop the others
                log.error(
                    "robot not served", extra={"robot": name, "event": "error", "error": str(exc)}
                )
        return decisions

    def _serve(self, name: str) -> Decision:
        now = self.clock()
        policy = self.config.policy(name)
        self._record_jobs(name, now)
        with self.store.sessions.begin() as session:
            stale = schedule.close_started_bookings(session, name)
        if stale:
            log.warning(
                "bookings of a dead process closed",
                extra={"robot": name, "event": "recovered", "bookings": stale},
            )
        scheduler = SchedulerConfig(risk=policy.risk, budget_risk=policy.budget_risk)
        with self.store.sessions.begin() as session:
            state = self._state(session, name, now, policy, scheduler)
            if policy.budget_share is not None:
                state = replace(state, budget=self._budget(session, name, now, policy, scheduler))
            windows = schedule.windows(session, name, since=now)
            requests = schedule.forced_requests(session, name)
            end = schedule.horizon_end(session, name)
            held = schedule.calibration_hold(session, name, at=now)
            if held is not None:  # only an operator's calibration runs until one acts
                by = schedule.requested_by(session, [r.run_id for r in requests if r.run_id])
                requests = [
                    r
                    for r in requests
                    if r.kind == "check" or by.get(r.run_id or -1) == Requester.OPERATOR
                ]
        decision = decide(now, state, windows, requests, scheduler, horizon_end=end)
        if held is not None and decision.kind == "calibration" and decision.run_id is None:
            decision = Decision(
                action="idle",
                reason=f"automatic calibrations held since {held.at.isoformat()} "
                f"({held.reason}); an operator must act: force one, or activate a version",
            )
        booked = None  # the triggers follow what is booked, after the hold
        if decision.kind is not None and decision.start is not None:
            if decision.deadline is not None and decision.duration is not None:
                booked = (decision.start, decision.deadline, decision.duration)
        self.wakeups[name] = [  # from now on: this tick has decided at now
            replace(w, id=f"{name} {w.id}")
            for w in wakeups(now, windows, booked, scheduler)
            if w.at > now
        ]
        with self.store.sessions.begin() as session:
            booking = schedule.book(session, name, decision, clock=self.clock)
            if decision.action == "alert":
                schedule.raise_alert(session, name, AlertKind.NO_WINDOW, decision.reason, at=now)
        extra = {"robot": name, "event": decision.action, "decision": decision.to_json()}
        log.info(decision.reason, extra=extra)
        due = decision.kind is not None and decision.start is not None and decision.start <= now
        if due:  # an alert with a window: late, but the earliest calibration there is
            self._run(name, decision, booking.id if booking is not None else None)
        return decision

    def _state(
        self, session, name: str, now: datetime, policy: RobotPolicy, config: SchedulerConfig
    ) -> RobotSchedulingState:
        """Return what the policy needs of ``name``: its risk curves, last check, durations.

        The curves carry the robot's knock hazard: its prior (``knock_every_h``
        of the service config, one in 40 h by default) updated by its knock
        alerts over its exposure since it was added (the time its plans
        cover; :func:`~service.runs.policy_view.plan_exposure`).
        """
        row = registry.robot_row(session, name)
        latest = history.latest_estimate(session, row.id)
        per_contact = seconds_per_contact(schedule.measured_runs(session, name))
        last_check = schedule.last_check(session, name)
        estimates = durations(per_contact, config)
        if latest is None or latest.state_version not in READABLE or not latest.filter_state:
            # never measured: out of tolerance until a run shows not
            return RobotSchedulingState(
                exceedance=_unknown, last_check=last_check, durations=estimates
            )
        setup = load_stored_setup(row)
        active = registry.active_version(session, name)  # what a calibration leaves, as the last
        knocks, since = schedule.knock_history(session, name)
        exposure = plan_exposure(session, name)
        hazard = policy.knock_prior.exposed(knocks, exposure(since, now), exposure)
        return scheduling_state(
            DriftFilter.from_state_dict(latest.filter_state),
            self.monitor.metric(row.setup_sha256, setup),
            policy.threshold_m,
            last_check=last_check,
            durations=estimates,
            check=robot_check_information(row, setup),
            calibration_covariance=None if active.run is None else active.covariance,
            knock=hazard,
        )

    @staticmethod
    def _budget(
        session, name: str, now: datetime, policy: RobotPolicy, config: SchedulerConfig
    ) -> Budget:
        """Return the robot's budget at ``now``: the last week replayed from a full bucket."""
        assert policy.budget_share is not None
        share = policy.budget_share
        cap = (
            SHIFT * share if policy.budget_cap_s is None else timedelta(seconds=policy.budget_cap_s)
        )
        start = now - LOOKBACK
        robot_id = registry.robot_row(session, name).id
        jobs = [(j.start, j.end) for j in schedule.stored_jobs(session, robot_id, since=start)]
        runs = schedule.spent_runs(session, name, since=start, now=now)
        level = replay(share, cap, start=start, level=cap, jobs=jobs, runs=runs, until=now)
        per_contact = seconds_per_contact(schedule.measured_runs(session, name))
        estimate = expected_durations(per_contact, config)
        return Budget(
            share=share,
            cap=cap,
            level=level,
            at=now,
            jobs=[j for j in jobs if j[1] > now],
            expected=typical(schedule.recent_robot_times(session, name), estimate),
        )

    def _record_jobs(self, name: str, now: datetime) -> None:
        """Record on each job started by ``now`` the active version and its error bound.

        The bound (mean + 2 std of the estimated TCP error) is the filter's
        prediction for the job's end: the worst the job can be, as known at
        its start (the uncertainty only grows until the next check).
        """
        with self.store.sessions.begin() as session:
            started = traceability.unrecorded_jobs(session, name, until=now)
            if not started:
                return
            row = registry.robot_row(session, name)
            latest = history.latest_estimate(session, row.id)
            filt = None
            if latest is not None and latest.state_version in READABLE and latest.filter_state:
                filt = DriftFilter.from_state_dict(latest.filter_state)
                metric = self.monitor.metric(row.setup_sha256, load_stored_setup(row))
            for job in started:
                bound = None
                if filt is not None:
                    x, p = filt.predicted(max(job.end, filt.time))
                    error = tcp_error(x[:N_OFFSETS], p[:N_OFFSETS, :N_OFFSETS], metric)
                    bound = error.rms_m + traceability.BOUND_STDS * error.std_m
                record = traceability.record_job_start(
                    session, name, job.id, at=now, error_bound_m=bound
                )
                log.info(
                    "job recorded",
                    extra={"robot": name, "event": "job", "job": record.to_json()},
                )

    def _run(self, name: str, decision: Decision, booking_id: int | None) -> None:
        """Run the decided operation with the guard armed for its window."""
        assert decision.deadline is not None and decision.window is not None
        request = Request(
            Requester.SCHEDULER, "zerocal serve", decision.reason[:500], serves=decision.run_id
        )
        self.guard.arm(decision.deadline, decision.window.before_job or "horizon end")
        extra = {"robot": name, "event": "start", "kind": decision.kind}
        log.info("operation starts", extra=extra)
        rejected: str | None = None  # why a calibration's candidate was not activated
        try:
            self._set_booking(booking_id, BookingState.STARTED)
            if decision.kind == "check":
                outcome = self.operations.run_check(name, request=request)
                run_id, accuracy = outcome.run, outcome.accuracy
            else:
                done = self.operations.run_calibration(name, request=request)
                run_id, accuracy = done.run, done.accuracy
                rejected = None if done.activated or _nothing_to_gain(done) else done.reason
            if decision.run_id is not None:  # the request (operator's, controller's) is served
                end_run_now(
                    self.store.sessions,
                    decision.run_id,
                    RunState.SUCCEEDED,
                    f"served by run {run_id}",
                    clock=self.clock,
                )
        except ZerocalError as exc:
            log.error(
                "operation ended early",
                extra={"robot": name, "event": "stopped", "error": str(exc)},
            )
            return
        finally:
            self.guard.disarm()
            self._set_booking(booking_id, BookingState.DONE)
        log.info("operation ended", extra={"robot": name, "run": run_id, "event": "ended"})
        self._again.set()  # decide again now: what the run measured may change the decision
        if rejected is not None:
            self._rejected(name, run_id, rejected)
        if accuracy is not None and accuracy.update.knock_suspected:
            self._knocked(name, run_id, request=rejected is None)

    def _rejected(self, name: str, run_id: int, reason: str) -> None:
        """Hold automatic calibrations: a candidate the gates did not activate needs an operator.

        Retrying at once would most likely meet the same gate (a wrong noise
        model, a changed cell, a knock the jump gate parks).
        """
        with self.store.sessions.begin() as session:
            schedule.raise_alert(
                session,
                name,
                AlertKind.CALIBRATION_REJECTED,
                f"run {run_id}: {reason}"[:500],
                at=self.clock(),
                run_id=run_id,
            )
        log.warning(
            "calibration not activated",
            extra={"robot": name, "run": run_id, "event": "rejected", "reason": reason},
        )

    def _knocked(self, name: str, run_id: int, *, request: bool = True) -> None:
        """Raise the knock alert and (``request``) ask for a calibration (a planned run)."""
        now = self.clock()
        with self.store.sessions.begin() as session:
            schedule.raise_alert(
                session,
                name,
                AlertKind.KNOCK,
                f"run {run_id}: a knock is suspected",
                at=now,
                run_id=run_id,
            )
            if request:
                row = registry.robot_row(session, name)
                session.add(
                    Run(
                        robot_id=row.id,
                        kind=RunKind.CALIBRATION.value,
                        requested_by=Requester.SCHEDULER.value,
                        requester="drift monitor",
                        reason=f"knock suspected at run {run_id}",
                        state=RunState.PLANNED.value,
                        created_at=now,
                    )
                )
        log.warning("knock suspected", extra={"robot": name, "run": run_id, "event": "knock"})

    def _set_booking(self, booking_id: int | None, state: BookingState) -> None:
        if booking_id is None:
            return
        with self.store.sessions.begin() as session:
            schedule.set_booking_state(session, booking_id, state)

    # -- the process --------------------------------------------------------------
    def stop(self, signum: int | None = None, _frame: FrameType | None = None) -> None:
        """Stop gracefully: a running operation stops at its next contact."""
        self.stopping.set()
        self.guard.arm(self.clock(), STOPPING)
        log.info("stopping", extra={"event": "stopping", "signal": signum})

    def release(self) -> None:
        """Give this process's robots up (after a graceful stop) for the others to take."""
        count = release(self.store.engine, self.owner)
        log.info("robots released", extra={"event": "released", "robots": count})

    def wake(self) -> None:
        """Tick now, from any thread (a write that may change a decision was stored).

        Outside :meth:`serve` (no scheduler running) it only marks that a tick is wanted.
        """
        self._again.set()
        if self._ticking.locked():  # the running tick sees the wish as it ends (see ticks)
            return
        scheduler = self._scheduler
        if scheduler is not None and scheduler.running and not self.stopping.is_set():
            scheduler.add_job(self.ticks, misfire_grace_time=None)  # once, now

    def ticks(self, _wakeup: Wakeup | None = None) -> None:
        """Tick until no run or write asked for another meanwhile; then rebuild the triggers.

        Called by every trigger (the interval, a window's start, a booking, a
        wake-up). When a tick is already running it returns at once: the
        running one ticks again (the wish is in ``_again``, set before the
        lock is tried, so none is lost between a tick's end and its release).
        """
        self._again.set()
        for _ in range(MAX_TICKS_AT_ONCE):
            if not self._again.is_set() or self.stopping.is_set():
                return
            if not self._ticking.acquire(blocking=False):
                return
            try:
                self._again.clear()
                self.tick()
                self._install_wakeups()
            finally:
                self._ticking.release()

    def _install_wakeups(self) -> None:
        """Replace the one-off triggers by the robots' (those this process serves) of the tick."""
        scheduler = self._scheduler
        if scheduler is None or not scheduler.running:
            return
        found = [w for name in sorted(self.owned) for w in self.wakeups.get(name, [])]
        install_triggers(scheduler, sorted(found, key=lambda w: w.at), self.ticks, WAKEUPS)

    def serve(self) -> None:
        """Tick (see the module docstring) until SIGTERM or SIGINT."""
        scheduler = BlockingScheduler(timezone=UTC)
        scheduler.add_jobstore(MemoryJobStore(), alias=WAKEUPS)
        scheduler.add_job(  # renew the fleet leases also while a long run holds the tick
            self.claim,
            IntervalTrigger(seconds=max(1.0, self.lease_s / 3)),
            max_instances=1,
            coalesce=True,
        )
        scheduler.add_job(
            self.ticks,
            IntervalTrigger(seconds=self.config.tick_s),
            next_run_time=datetime.now(UTC),
            max_instances=1,
            coalesce=True,
            misfire_grace_time=max(1, int(self.config.tick_s)),
        )
        self._scheduler = scheduler

        def stop(signum: int, frame: FrameType | None) -> None:
            self.stop(signum, frame)
            scheduler.shutdown(wait=True)  # the running tick ends at its next contact

        signal.signal(signal.SIGTERM, stop)
        signal.signal(signal.SIGINT, stop)
        # Other processes' writes wake it too: NOTIFY on PostgreSQL, a polled counter on SQLite.
        watch = Listener if self.store.engine.dialect.name == "postgresql" else Poller
        listener = watch(self.store.engine, lambda _robot: self.wake()).start()
        log.info("serving", extra={"event": "serving", "tick_s": self.config.tick_s})
        try:
            scheduler.start()
        finally:
            listener.stop()
        self.release()


def _nothing_to_gain(done: CalibrationOutcome) -> bool:
    """Return whether the candidate lost only because the active version is already good.

    The held-out gate then found the active version predicting the held-out
    contacts within the noise: no fault to hold calibrations for.
    """
    deciding = done.gates.deciding
    return (
        deciding is not None
        and deciding.name == "held_out"
        and bool(deciding.figures.get("active_within_noise"))
    )


def _unknown(_t: datetime) -> float:
    """Return the risk of a robot never measured: out of tolerance until a run shows not."""
    return 1.0
