"""The operations on a stored robot: a check, a calibration, and the recovery after a crash.

:class:`Operations` binds an engine and a clock. Each run:

0. resolves its robot once (:func:`service.runs.journal.run_robot`: its
   record, setup and config), handed to every step down to the monitor;
1. takes the robot's lock (:func:`service.store.locks.hold_robot`): a second
   run of the same robot, in this process or another, is refused naming the
   run that holds it;
2. writes itself through :mod:`service.runs.journal` one committed step at a
   time (the phase, each contact as measured), so a crash leaves a run that
   :meth:`Operations.recover` marks ``aborted`` at the next start;
3. drives the robot through :mod:`service.drivers.connect` (the robot's
   emulated arm, or its UR controller) with the active version's offsets.

A check writes contacts (role ``check``, each with its distance from the plate
under the active version) and its run, never a version. A calibration designs
its poses under the cell-time budget, holds out every k-th contact, solves the
fit contacts read back from the store, runs the gates
(:mod:`service.runs.gates`), and writes the candidate, its registry move (activate,
park or reject) and the run's end in one transaction.

``phase_hook`` (optional) is called with the name of each step as it is
reached, ``"probing: contact <k>"`` after each stored contact and
``"writing version: in transaction"`` inside the version's transaction: the
crash tests kill the process there.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session, sessionmaker

from calibration.design.check import choose_check_poses
from calibration.design.design import candidate_pool, select
from calibration.design.sampler import ContactPoses, poses_from_joints
from calibration.errors import ZerocalError
from calibration.identify.kinematic import solve_model
from calibration.identify.levels import Prior, design_level
from calibration.identify.problem import Planes, Problem
from calibration.identify.result import CalibrationResult
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.probing.procedure import probe_contacts
from calibration.probing.result import ProbingProgress, ProbingResult
from calibration.probing.robot import Robot
from service.core.clock import Clock
from service.drivers.connect import UrFactory, connect
from service.drivers.ur import UrRobot
from service.runs.gates import GateReport, evaluate_gates, held_out_mask
from service.runs.journal import (
    ContactWriter,
    Request,
    RunRobot,
    abort_interrupted,
    begin_run,
    end_run,
    end_run_now,
    enter_phase,
    run_robot,
    stored_samples,
)
from service.runs.monitor import Monitor, MonitorUpdate
from service.runs.outcomes import CalibrationOutcome, CheckOutcome
from service.runs.provenance import (
    learned_noise,
    solve_config,
    version_payload,
    version_planes,
    version_setup,
)
from service.scheduling.deadline import DeadlineReached
from service.store import registry
from service.store.locks import RobotHold, hold_robot
from service.store.models import ContactRole, RobotRow, RunKind, RunState
from service.store.registry import StoredRobot, VersionRecord

PhaseHook = Callable[[str], None]
POOL = 2000  # candidate poses the designs choose from


class Operations:
    """Checks and calibrations of the store's robots, one run per robot at a time.

    Parameters
    ----------
    engine : Engine
        The store (migrated).
    clock : callable
        Returns the time now, aware UTC.
    lease_s : float
        Lease of a robot's lock on SQLite [s] (renewed while the run lives).
    phase_hook : callable, optional
        See the module docstring.
    arm_hook : callable, optional
        Called with the arm once it is connected, before it moves: the tests
        inject faults into the emulated arm there (a plate gone, a spike).
    ur_factory : callable
        Connects a ``--driver ur`` robot at its address (default: ur-rtde's
        interfaces, :class:`service.drivers.ur.UrRobot`).
    monitor : Monitor, optional
        The drift monitor, fed with every run that ends (its estimate rides
        on the outcome as ``accuracy``).
    """

    def __init__(
        self,
        engine: Engine,
        *,
        clock: Clock,
        lease_s: float = 30.0,
        phase_hook: PhaseHook | None = None,
        arm_hook: Callable[[Robot], None] | None = None,
        ur_factory: UrFactory = UrRobot,
        monitor: Monitor | None = None,
    ) -> None:
        self.engine, self.clock, self.lease_s = engine, clock, lease_s
        self.sessions = sessionmaker(engine, expire_on_commit=False)
        self._hook = phase_hook or (lambda _phase: None)
        self._arm_hook = arm_hook
        self._ur_factory = ur_factory
        self.monitor = monitor

    def recover(self) -> list[int]:
        """Mark runs that a dead process left ``running`` as ``aborted``; return their ids."""
        return abort_interrupted(self.engine, clock=self.clock)

    # -- check ------------------------------------------------------------------
    def run_check(self, robot: str, n: int | None = None, *, request: Request) -> CheckOutcome:
        """Touch the robot's check poses (``n``, default from its config); store the contacts."""
        resolved = self._resolve(robot)
        n = resolved.config.check_contacts if n is None else n
        with hold_robot(
            self.engine, resolved.id, robot=resolved.name, clock=self.clock, lease_s=self.lease_s
        ) as hold:
            run_id = begin_run(self.sessions, resolved.id, RunKind.CHECK, request, clock=self.clock)
            try:
                hold.attach(run_id)
                checked = self._check(hold, resolved, n, run_id)
            except BaseException as exc:
                self._fail(run_id, exc)
                raise
        return replace(checked, accuracy=self._monitored(resolved, run_id))

    def _check(self, hold: RobotHold, robot: RunRobot, n: int, run_id: int) -> CheckOutcome:
        setup = robot.setup
        with self.sessions() as session:
            active = registry.active_version(session, robot.stored)
        poses = self._check_poses(robot, n)
        planes = version_planes(setup, active)
        measured = version_setup(setup, active)  # the active version's whole arm
        residuals: list[float] = []

        def residual_of(plate: int, q_read: np.ndarray) -> float:
            value = _distance(measured, planes, plate, q_read, active.offsets)
            residuals.append(value)
            return value

        result = self._probe(
            hold, run_id, robot, poses, active.offsets, lambda _k: ContactRole.CHECK, residual_of
        )
        cell_time = float(np.nansum(result.cell_time))
        failed = len(result.failures)
        end_run_now(
            self.sessions,
            run_id,
            RunState.SUCCEEDED,
            f"{len(residuals)} check contacts with version {active.version}, {failed} poses failed",
            clock=self.clock,
            cell_time_s=cell_time,
        )
        return CheckOutcome(
            robot=robot.name,
            run=run_id,
            version=active.version,
            residuals_m=np.array(residuals),
            cell_time_s=cell_time,
            failed_poses=failed,
        )

    def _check_poses(self, robot: RunRobot, n: int) -> ContactPoses:
        """Return the robot's first ``n`` check poses, designed once and stored with the robot."""
        setup = robot.setup
        with self.sessions.begin() as session:
            row = session.get_one(RobotRow, robot.id)  # the poses' column, which a check writes
            stored = row.check_poses
            if stored is None or len(stored["plate"]) < n:
                rng = np.random.default_rng([robot.id, 0xC4EC])
                pool = candidate_pool(setup, POOL, rng)
                chosen = choose_check_poses(setup, pool, n, sigma_m=robot.config.contact_sigma_m)
                stored = {
                    "plate": [int(p) for p in pool.plate_index[chosen]],
                    "q": [[float(v) for v in q] for q in pool.q[chosen]],
                }
                row.check_poses = stored
        poses = poses_from_joints(
            setup, np.array(stored["plate"][:n], dtype=int), np.array(stored["q"][:n], dtype=float)
        )
        return replace(poses, in_visiting_order=False)  # the probing orders the route

    # -- calibration --------------------------------------------------------------
    def run_calibration(
        self,
        robot: str,
        *,
        request: Request,
        budget_s: float | None = None,
        contacts: int | None = None,
    ) -> CalibrationOutcome:
        """Design, probe, solve, gate; store the candidate and activate it when every gate passes.

        ``budget_s``: the cell time the run may take [s]; ``contacts``: the most
        contacts to plan; both default to the robot's config.
        """
        resolved = self._resolve(robot)
        config = resolved.config
        budget_s = config.calibration_budget_s if budget_s is None else budget_s
        contacts = config.calibration_contacts if contacts is None else contacts
        with hold_robot(
            self.engine, resolved.id, robot=resolved.name, clock=self.clock, lease_s=self.lease_s
        ) as hold:
            with self.sessions() as session:
                active = registry.active_version(session, resolved.stored)
                noise = learned_noise(session, config.noise, active)
            # The run weighs, designs and judges with the noise its robot has shown.
            resolved = replace(resolved, config=replace(config, noise=noise))
            settings = solve_config(noise, active.offsets, config.calibration_model)
            run_id = begin_run(
                self.sessions,
                resolved.id,
                RunKind.CALIBRATION,
                request,
                clock=self.clock,
                solve_config=settings,
            )
            try:
                hold.attach(run_id)
                self._hook("planning")
                calibrated = self._calibrate(hold, resolved, active, run_id, budget_s, contacts)
            except BaseException as exc:
                self._fail(run_id, exc)
                raise
        return replace(calibrated, accuracy=self._monitored(resolved, run_id))

    def _monitored(self, robot: RunRobot, run_id: int) -> MonitorUpdate | None:
        """Feed the ended run to the drift monitor, if there is one; return its estimate."""
        return None if self.monitor is None else self.monitor.after_run(robot, run_id)

    def _calibrate(
        self,
        hold: RobotHold,
        robot: RunRobot,
        active: VersionRecord,
        run_id: int,
        budget_s: float,
        contacts: int,
    ) -> CalibrationOutcome:
        setup, config = robot.setup, robot.config
        rng = np.random.default_rng([robot.id, run_id])
        pool = candidate_pool(setup, max(POOL, contacts), rng)
        design = select(
            setup,
            pool,
            contacts,
            q_std=config.noise.q_std,
            p_std=config.noise.p_std,
            time_budget_s=budget_s,
            level=design_level(setup.robot, config.calibration_model, Prior.of_setup(setup)),
        )
        held = held_out_mask(len(design.poses), config.gates.held_out_every)
        roles = lambda k: ContactRole.HELD_OUT if k < len(held) and held[k] else ContactRole.FIT  # noqa: E731
        result = self._probe(hold, run_id, robot, design.poses, active.offsets, roles, None)
        result.raise_for_failure()
        enter_phase(self.sessions, run_id, "solving")
        self._hook("solving")
        with self.sessions() as session:
            fit, _ = stored_samples(session, run_id, _plate_names(setup), [ContactRole.FIT])
            held_out, _ = stored_samples(
                session, run_id, _plate_names(setup), [ContactRole.HELD_OUT]
            )
        solved = solve_model(
            setup,
            fit,
            model=config.calibration_model,
            noise=config.noise,
            prior_offsets=active.offsets,
            max_tcp_error_m=config.gates.max_tcp_error_m,
        )
        enter_phase(self.sessions, run_id, "gating")
        self._hook("gating")
        report = evaluate_gates(
            setup,
            solved,
            held_out,
            fit,
            active.offsets,
            design.identifiable,
            config.gates,
            config.noise,
            active_robot=active.model.robot_model(setup.robot),
        )
        enter_phase(self.sessions, run_id, "writing version")
        self._hook("writing version")
        hold.check()  # a run that lost the robot writes no version
        cell_time = float(np.nansum(result.cell_time))
        with self.sessions.begin() as session:
            candidate, state, reason = self._store_version(
                session, robot.stored, run_id, solved, report
            )
            end_run(session, run_id, state, reason, clock=self.clock, cell_time_s=cell_time)
            self._hook("writing version: in transaction")
        return CalibrationOutcome(
            robot=robot.name,
            run=run_id,
            state=state,
            reason=reason,
            candidate=candidate,
            gates=report,
            result=solved,
            contacts=len(fit) + len(held_out),
            held_out=len(held_out),
            cell_time_s=cell_time,
        )

    def _store_version(
        self,
        session: Session,
        robot: StoredRobot,
        run_id: int,
        solved: CalibrationResult,
        report: GateReport,
    ) -> tuple[VersionRecord, RunState, str]:
        """Add the candidate and move it as the gates say; return it, the run's end and why."""
        who = f"run {run_id}"
        candidate = registry.add_candidate(
            session,
            robot,
            **version_payload(solved, report),
            run_id=run_id,
            who=who,
            clock=self.clock,
        )
        summary = report.summary()
        if report.outcome == "activate":
            moved = registry.activate(
                session, robot, candidate.version, who=who, reason=summary, clock=self.clock
            )
            return moved, RunState.SUCCEEDED, f"version {candidate.version} activated: {summary}"
        if report.outcome == "park":
            moved = registry.park(
                session, robot, candidate.version, who=who, reason=summary, clock=self.clock
            )
            return (
                moved,
                RunState.SUCCEEDED,
                f"version {candidate.version} parked for an operator: {summary}",
            )
        moved = registry.reject(
            session, robot, candidate.version, who=who, reason=summary, clock=self.clock
        )
        return moved, RunState.REJECTED, f"version {candidate.version} rejected: {summary}"

    # -- shared steps -------------------------------------------------------------
    def _resolve(self, robot: str) -> RunRobot:
        """Return the robot called ``robot``, looked up once for the whole run."""
        with self.sessions() as session:
            return run_robot(session, robot)

    def _probe(
        self,
        hold: RobotHold,
        run_id: int,
        robot: RunRobot,
        poses: ContactPoses,
        offsets: np.ndarray,
        role_of: Callable[[int], ContactRole],
        residual_of: Callable[[int, np.ndarray], float | None] | None,
    ) -> ProbingResult:
        """Drive the poses with ``offsets``, committing each contact as it comes."""
        setup = robot.setup
        enter_phase(self.sessions, run_id, "probing")
        self._hook("probing")
        names = _plate_names(setup)
        writer = ContactWriter(
            self.sessions, run_id, started=self.clock(), role_of=role_of, residual_of=residual_of
        )

        def store(progress: ProbingProgress) -> None:
            hold.check()  # a run that lost its hold stops moving the robot
            if progress.q_read is None or progress.plate_index is None:
                return
            assert progress.wrench is not None and progress.t is not None
            writer.add(
                progress.plate_index,
                names[progress.plate_index],
                progress.q_read,
                progress.wrench,
                progress.t,
            )
            self._hook(f"probing: contact {writer.count}")

        with connect(
            self.sessions, robot.id, setup, clock=self.clock, ur_factory=self._ur_factory
        ) as arm:
            if self._arm_hook is not None:
                self._arm_hook(arm)
            return probe_contacts(arm, setup, poses, offsets=offsets, progress=store)

    def _fail(self, run_id: int, exc: BaseException) -> None:
        """Commit the run's end after ``exc``: interrupted (aborted) or failed, with the reason."""
        if isinstance(exc, KeyboardInterrupt):
            state, reason = RunState.ABORTED, "interrupted by the operator"
        elif isinstance(exc, DeadlineReached):  # brought to a safe stop before a planned job
            state, reason = RunState.ABORTED, str(exc)
        elif isinstance(exc, ZerocalError):
            state, reason = RunState.FAILED, f"{type(exc).__name__}: {exc}"
        else:
            state, reason = RunState.FAILED, f"internal error {type(exc).__name__}: {exc}"
        end_run_now(self.sessions, run_id, state, reason, clock=self.clock)


def _plate_names(setup: CellSetup) -> list[str]:
    return [p.name for p in setup.plates]


def _distance(
    setup: CellSetup, planes: Planes, plate: int, q_read: np.ndarray, offsets: np.ndarray
) -> float:
    """Return the signed distance [m] of one contact from its plate with ``offsets``."""
    samples = ContactSamples(plate_index=np.array([plate]), q_read=np.asarray(q_read)[None, :])
    residuals, _, _ = Problem.build(setup, samples).evaluate(offsets, planes)
    return float(residuals[0])


__all__ = ["CalibrationOutcome", "CheckOutcome", "Operations", "Request"]
