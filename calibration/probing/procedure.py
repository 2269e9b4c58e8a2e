"""Touching the plates: the contact-probing procedure over the ``Robot`` protocol.

A robot is reached only through :class:`calibration.probing.robot.Robot`,
implemented by the MuJoCo emulator (:mod:`sim.emulator`) and by the UR driver
(:mod:`service.drivers.ur`). :func:`probe_contacts` drives any of them through
planned contact poses and returns the recorded contacts; it never turns a
doubtful touch into a sample.

Per pose (heights: the probe centre's signed distance from the *expected*
calibration plane in the nominal model at ``q_read + offsets``), timed per
phase (:data:`PHASES`, ``ProbingResult.phase_time``):

1. transit: joint moves to the pose's ``clearance`` configuration, through a
   raised via when the direct line would pass through a plate
   (:func:`calibration.design.transit.transit`);
2. fast approach to the top of the slow window, the predicted surface plus
   ``window_sigmas`` predicted stds (:class:`SurfacePredictor`): once the
   prediction is confident (std <= ``confident_spread``) by one joint move
   that never dips below it (:func:`calibration.design.transit.near_surface`),
   before that (the first touches) by a joint move to ``standoff`` and a
   guarded straight approach at ``fast_speed``;
3. slow approach at ``search_speed`` until the force crosses the threshold,
   at most ``tolerance`` past the expected plane;
4. confirm: back off ``confirm_backoff``, touch again at ``slow_speed``; a
   surface is met again where it was, a spike is not. The second touch is
   checked (not ``tolerance`` before the expected surface, force within
   ``max_force_angle`` of the normal) and recorded;
5. retract: straight off by ``departure``, then a joint move up to clearance
   (straight all the way when that line would dip, or ``departure`` is 0).

The route: a plan in visiting order (``plan.in_visiting_order``: the design's
tour, a planned-poses file, :func:`calibration.design.tour.in_visiting_order`) is
driven exactly in its order, so the design's cell-time estimate describes the
route driven. A plan without one (random poses) is put in the same tour
(:func:`calibration.design.tour.visiting_order`) once, from the robot's pose, unless
``ProbingConfig.reorder`` is off (then it is driven as given).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calibration.design.ik import DEFAULT_CLEARANCE, DEFAULT_STANDOFF, standoff_solutions
from calibration.design.tour import visiting_order
from calibration.design.transit import NEAR_TOLERANCE, lowest_height, near_surface, transit
from calibration.errors import (
    ContactNotDetected,
    EarlyContact,
    IKFailed,
    NoSafeTransit,
    OutsideJointLimits,
    ProbingError,
    RobotConnectionLost,
    RobotError,
    UnconfirmedContact,
    ZerocalError,
)
from calibration.io.setup import CellSetup
from calibration.models.kinematics import check_joints, tcp_pose_jacobian
from calibration.probing.result import (
    PHASES,
    PhaseClock,
    PoseFailure,
    ProbingProgress,
    ProbingResult,
    build_result,
    progress_after,
    wrench_in_flange,
)
from calibration.probing.robot import ContactPlan, ContactReading, ControllerState, Robot
from calibration.probing.surface_predictor import SurfacePredictor

__all__ = ["PHASES", "ProbingConfig", "probe_contacts"]


@dataclass(frozen=True, kw_only=True)
class ProbingConfig:
    """Distances [m], speeds [m/s, rad/s], forces [N] and angles [rad] of the procedure.

    ``reorder``: a plan that is not in visiting order (random poses) is put in
    the shortest tour found from the robot's pose (True) or driven as given
    (False). A plan in visiting order is always driven as given.

    Speeds: ``fast_speed`` the guarded approach from the stand-off to the
    slow window, ``search_speed`` the first touch through the window,
    ``slow_speed`` the confirming touch (the sample: its speed sets the
    contact accuracy), ``transit_speed`` and ``transit_acceleration`` joint
    moves [rad/s, rad/s^2], ``linear_speed`` the retract. When the surface
    is predicted with a std of at most ``confident_spread`` [m], one joint
    move goes straight to the slow window's top (0: never). The retract goes
    ``departure`` [m] straight, then by a joint move (0: straight all the way).
    """

    standoff: float = DEFAULT_STANDOFF
    clearance: float = DEFAULT_CLEARANCE
    tolerance: float = 0.006
    slow_window: float = 0.0003
    fast_speed: float = 0.05
    search_speed: float = 0.008
    slow_speed: float = 0.002
    confident_spread: float = 0.0005
    departure: float = 0.001
    force_threshold: float = 5.0
    max_force_angle: float = np.radians(30.0)
    confirm_backoff: float = 0.0003
    confirm_tolerance: float = 0.0001
    transit_speed: float = 3.0
    transit_acceleration: float = 8.0
    linear_speed: float = 0.25
    window_sigmas: float = 4.0
    prior_offset_std: float = 0.005
    prior_plate_std: float = 0.005
    height_noise_std: float = 1e-4
    reorder: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.slow_window < self.tolerance < self.standoff < self.clearance:
            raise ValueError(
                "need 0 < slow_window < tolerance < standoff < clearance, got "
                f"{self.slow_window}, {self.tolerance}, {self.standoff}, {self.clearance}"
            )
        speeds = (self.fast_speed, self.search_speed, self.slow_speed, self.linear_speed)
        if min(*speeds, self.transit_speed, self.transit_acceleration, self.force_threshold) <= 0:
            raise ValueError("speeds, accelerations and the force threshold must be positive")
        if min(self.confident_spread, self.departure) < 0:
            raise ValueError("confident_spread and departure must be >= 0")


class _Run:
    """One probing run: the robot, the plan, and what has been recorded so far."""

    def __init__(
        self,
        robot: Robot,
        setup: CellSetup,
        plan: ContactPlan,
        offsets: np.ndarray,
        config: ProbingConfig,
    ) -> None:
        self.robot, self.setup, self.plan, self.config = robot, setup, plan, config
        self.offsets = offsets
        self.plate: int | None = None  # the plate the probe was last near
        self.q_clear: np.ndarray | None = None  # the clearance configuration above it
        self.phases = PhaseClock(robot.time)
        self.predictor = SurfacePredictor(
            setup, config.prior_offset_std, config.prior_plate_std, config.height_noise_std
        )

    def height(self, q_read: np.ndarray, plate: int) -> float:
        """Return the TCP's height above the expected plane of ``plate`` [m]."""
        p = self.setup.plates[plate]
        tcp, _, _ = tcp_pose_jacobian(
            self.setup.robot, (q_read + self.offsets)[None], self.setup.probe.tcp_in_flange
        )
        return float(p.normal @ tcp[0] - p.plane_height(self.setup.probe.radius))

    def retract_to_clearance(self) -> None:
        """Back away along the last plate's normal until the TCP is at ``clearance``."""
        if self.plate is None:
            return
        height = self.height(self.robot.read_joints(), self.plate)
        if height < self.config.clearance - NEAR_TOLERANCE:
            normal = self.setup.plates[self.plate].normal
            self.robot.retract(
                normal * (self.config.clearance - height), speed=self.config.linear_speed
            )

    def depart(self) -> None:
        """Leave a contact for clearance: straight off by ``departure``, then a joint move."""
        cfg, robot = self.config, self.robot
        if self.plate is not None and cfg.departure > 0 and self.q_clear is not None:
            robot.retract(
                self.setup.plates[self.plate].normal * cfg.departure, speed=cfg.linear_speed
            )
            q_here = robot.read_joints() + self.offsets
            lowest = lowest_height(self.setup, q_here, self.q_clear, self.plate)
            q_read = self.q_clear - self.offsets  # the transit's end: inside the limits
            if lowest >= self.height(q_here - self.offsets, self.plate) - NEAR_TOLERANCE:
                robot.move_joints(q_read, **self.joint_move)
        self.retract_to_clearance()

    def retract_after_interrupt(self, interrupt: KeyboardInterrupt) -> None:
        """Stop the arm and retract it to clearance after Ctrl-C, best effort.

        A failure of either is not raised over the interrupt (the user asked
        to stop) but added to it as a note, so that it is reported with it.
        """
        try:
            self.robot.stop()
            if self.robot.state() is ControllerState.READY:
                self.retract_to_clearance()
            else:
                interrupt.add_note(
                    f"the arm was not retracted: the robot is {self.robot.state().value}"
                )
        except Exception as exc:  # reported on the interrupt, see the docstring
            interrupt.add_note(
                f"retracting the arm after the interrupt failed: {type(exc).__name__}: {exc}"
            )

    def probe(
        self, k: int, q_clear: np.ndarray, q_stand: np.ndarray
    ) -> tuple[ContactReading, float]:
        """Touch planned pose ``k``; return the contact reading and its height [m].

        Every joint target of the pose (the transit's waypoints and the move
        down from clearance) is checked against the joint limits before the
        arm moves: one outside them is an :class:`OutsideJointLimits`.
        """
        robot, cfg = self.robot, self.config
        plate = int(self.plan.plate_index[k])
        direction = np.asarray(self.plan.approach[k], dtype=float)
        normal = self.setup.plates[plate].normal
        self.retract_to_clearance()
        self.phases.lap("retract")
        waypoints = transit(self.setup, robot.read_joints() + self.offsets, q_clear)
        if waypoints is None:
            raise NoSafeTransit(k)
        path = [self.command(k, q_model, "transit") for q_model in waypoints]
        # Whole turns the transit chose carry on to the poses below the clearance
        # one. Where that carries a joint out of its limits the pose is skipped:
        # the other values of the same pose are a whole turn from where the arm
        # is, and reaching one would wind that joint a full turn beside the plate.
        q_stand = q_stand + (waypoints[-1] - q_clear)
        near, slow_from = self.descent(k, plate, waypoints[-1])
        if near is None:
            down = self.command(k, q_stand, "move down to the stand-off")
        else:
            down = self.command(k, near, "move down to just above the predicted surface")
        for q_read in path:
            robot.move_joints(q_read, **self.joint_move)
        self.plate, self.q_clear = plate, waypoints[-1]
        self.phases.lap("transit")
        touch = self.first_touch(k, plate, down, near is not None, slow_from)
        # Touch again slowly from just above: a surface is met where it was, a
        # spike of the force signal is not. The second touch is the sample.
        first = self.height(touch.q_read, plate)
        robot.retract(normal * cfg.confirm_backoff, speed=cfg.slow_speed * 5)
        again = self.touch(direction, cfg.slow_speed, 2 * cfg.confirm_backoff)
        self.phases.lap("confirm")
        second = self.height(again.q_read, plate) if again.contacted else None
        if second is None or abs(second - first) > cfg.confirm_tolerance:
            moved = None if second is None else abs(second - first)
            raise UnconfirmedContact(k, touch.max_force, moved)
        self.check(k, again, normal, second)
        return again, second

    def command(self, k: int, q_model: np.ndarray, move: str) -> np.ndarray:
        """Return the readings (6,) [rad] that put the arm at model angles ``q_model`` (6,).

        Raises
        ------
        OutsideJointLimits
            When a reading is outside the robot's joint limits (the limits
            hold for what the controller is commanded, the readings).
        """
        robot = self.setup.robot
        q_read = q_model - self.offsets
        outside = np.flatnonzero((q_read < robot.lower) | (q_read > robot.upper))
        if outside.size:
            j = int(outside[0])
            raise OutsideJointLimits(
                k, robot.joint_names[j], float(q_read[j]), robot.lower[j], robot.upper[j], move
            )
        return q_read

    @property
    def joint_move(self) -> dict[str, float]:
        """Return the speed and acceleration of joint moves."""
        return {
            "speed": self.config.transit_speed,
            "acceleration": self.config.transit_acceleration,
        }

    def descent(self, k: int, plate: int, q_clear: np.ndarray) -> tuple[np.ndarray | None, float]:
        """Return where the move down from clearance ends, and the slow window's top [m].

        The first is model angles (6,) just above the predicted surface when
        the prediction is confident (std at most ``confident_spread``) and
        one joint move from ``q_clear`` (6,) reaches them without dipping
        below or turning a joint by more than half a turn (a wind, not a
        descent of a few centimetres), else None: the move goes to the
        stand-off, followed by a fast guarded approach.
        """
        cfg = self.config
        direction = np.asarray(self.plan.approach[k], dtype=float)
        slow_from, spread = self.predictor.slow_from(
            self.plan.q[k],
            plate,
            sigmas=cfg.window_sigmas,
            cap=cfg.tolerance,
            margin=cfg.slow_window,
        )
        near = None
        if spread <= cfg.confident_spread and 0 < slow_from < cfg.standoff:
            near = near_surface(self.setup, self.plan.q[k], direction, q_clear, plate, slow_from)
        if near is not None and np.max(np.abs(near - q_clear)) > np.pi:
            near = None
        return near, slow_from

    def first_touch(
        self, k: int, plate: int, q_down: np.ndarray, near: bool, slow_from: float
    ) -> ContactReading:
        """Move down from clearance, approach fast to the slow window, then slowly to a touch.

        ``q_down``: the readings (6,) the move down goes to (:meth:`descent`):
        just above the predicted surface when ``near``, the stand-off else,
        followed by a fast guarded approach to ``slow_from`` [m] above the
        expected surface.
        """
        robot, cfg = self.robot, self.config
        direction = np.asarray(self.plan.approach[k], dtype=float)
        touch = None
        robot.move_joints(q_down, **self.joint_move)
        if not near:
            self.phases.lap("transit")
            start = self.height(robot.read_joints(), plate)
            if start - slow_from > 1e-4:
                touch = self.touch(direction, cfg.fast_speed, start - slow_from)
                touch = touch if touch.contacted else None
        self.phases.lap("fast approach")
        if touch is None:
            travel = self.height(robot.read_joints(), plate) + cfg.tolerance
            touch = self.touch(direction, cfg.search_speed, travel)
            self.phases.lap("slow approach")
            if not touch.contacted:
                raise ContactNotDetected(k, touch.max_force, travel)
        return touch

    def touch(self, direction: np.ndarray, speed: float, travel: float) -> ContactReading:
        """Tare, then approach along ``direction`` at ``speed`` for at most ``travel``."""
        self.robot.tare()
        return self.robot.approach(
            direction,
            speed=speed,
            force_threshold=self.config.force_threshold,
            max_travel=travel,
        )

    def check(self, k: int, reading: ContactReading, normal: np.ndarray, height: float) -> None:
        """Raise ``EarlyContact`` when a confirmed touch is not the plate."""
        cfg = self.config
        force = reading.wrench[:3]
        magnitude = float(np.linalg.norm(force))
        angle = float(np.arccos(np.clip(force @ normal / max(magnitude, 1e-12), -1.0, 1.0)))
        if height > cfg.tolerance:
            raise EarlyContact(k, height, angle, "contact far before the expected surface")
        if angle > cfg.max_force_angle:
            raise EarlyContact(k, height, angle, "contact force not along the plate normal")

    def recover(self) -> ZerocalError | None:
        """After a robot error: clear it if possible and retract; return a second error."""
        try:
            state = self.robot.state()
            if state is ControllerState.DISCONNECTED:
                self.robot.reconnect()
            elif state is ControllerState.PROTECTIVE_STOP:
                self.robot.unlock_protective_stop()
            if self.robot.state() is ControllerState.READY:
                self.retract_to_clearance()
        except ZerocalError as exc:
            # The run is aborted already; the second error (the reconnect
            # failing, say) is reported too, and the arm stays where it is.
            self.plate = None
            return exc
        return None


def probe_contacts(
    robot: Robot,
    setup: CellSetup,
    plan: ContactPlan,
    *,
    offsets: np.ndarray | None = None,
    config: ProbingConfig | None = None,
    progress: Callable[[ProbingProgress], None] | None = None,
) -> ProbingResult:
    """Return the contacts made by driving ``robot`` through the planned poses.

    Parameters
    ----------
    plan : ContactPlan
        ``plate_index`` (n_poses,), ``q`` (n_poses, 6) model angles at contact
        [rad], ``approach`` (n_poses, 3), ``in_visiting_order``: e.g. from
        :func:`calibration.design.design.select` (in visiting order) or
        :func:`calibration.design.sampler.sample_contact_poses` (not). See the module
        docstring for the order the poses are visited in.
    offsets : ndarray, shape (6,), optional
        Current offset estimate [rad]; the plan's model angles are commanded
        as readings ``q - offsets``. Zero by default.
    progress : callable, optional
        Called with a :class:`ProbingProgress` after every pose.

    A pose whose touch is missing, early, off the normal or unconfirmed,
    that has no stand-off or clearance configuration (an ``IKFailed``), or
    one of whose joint moves would command a joint outside its limits (an
    ``OutsideJointLimits``, raised before the arm moves), is skipped (a
    :class:`PoseFailure`); a robot error (protective stop,
    connection loss, unstable emulation) ends the run after clearing it and
    retracting where possible, reported in ``aborted``. Neither yields a
    sample. :meth:`ProbingResult.raise_for_failure` turns an aborted or empty
    run into its error.

    Raises
    ------
    ValueError
        When the plan or the offsets have the wrong shape, or name a plate the
        setup does not have (before anything moves).
    KeyboardInterrupt
        Re-raised after stopping the arm and retracting it to clearance (best
        effort; an error of that retract is added to it as a note).
    """
    cfg = config or ProbingConfig()
    offsets = np.zeros(6) if offsets is None else np.asarray(offsets, dtype=float)
    if offsets.shape != (6,):
        raise ValueError(f"offsets must have shape (6,), got {offsets.shape}")
    q_plan = check_joints(plan.q, "plan.q")
    n = len(q_plan)
    plate_index = np.asarray(plan.plate_index)
    approach = np.asarray(plan.approach, dtype=float)
    if plate_index.shape != (n,) or approach.shape != (n, 3):
        raise ValueError(f"plan needs plate_index ({n},) and approach ({n}, 3)")
    if n and not (0 <= plate_index.min() and plate_index.max() < len(setup.plates)):
        raise ValueError("plan.plate_index refers to a plate the setup does not have")
    run = _Run(robot, setup, plan, offsets, cfg)
    try:
        return _drive(run, _visiting_order(robot, plan, offsets, cfg), progress)
    except KeyboardInterrupt as interrupt:
        run.retract_after_interrupt(interrupt)
        raise


def _visiting_order(
    robot: Robot, plan: ContactPlan, offsets: np.ndarray, cfg: ProbingConfig
) -> np.ndarray:
    """Return the order (n_poses,) to drive the plan in (see the module docstring)."""
    n = len(plan.q)
    if plan.in_visiting_order or not cfg.reorder or n < 2:
        return np.arange(n)
    order, _ = visiting_order(np.asarray(plan.q, dtype=float), robot.read_joints() + offsets)
    return order


def _drive(
    run: _Run, order: np.ndarray, progress: Callable[[ProbingProgress], None] | None
) -> ProbingResult:
    """Probe the poses in ``order``; return what was recorded and what failed."""
    robot, setup, cfg, offsets = run.robot, run.setup, run.config, run.offsets
    q_plan = np.asarray(run.plan.q, dtype=float)
    plate_index = np.asarray(run.plan.plate_index)
    approach = np.asarray(run.plan.approach, dtype=float)
    n = len(q_plan)
    q_clear, clear_ok = standoff_solutions(setup, q_plan, approach, cfg.clearance)
    q_stand, stand_ok = standoff_solutions(setup, q_plan, approach, cfg.standoff)
    rows: list[tuple[int, int, ContactReading, float]] = []
    failures: list[PoseFailure] = []
    cell_time: list[float] = []
    phase_time: list[np.ndarray] = []
    aborted: ZerocalError | None = None
    for k in (int(i) for i in order):
        if not (clear_ok[k] and stand_ok[k]):
            # Nothing moves for a pose that cannot be approached: no cell time.
            failures.append(PoseFailure(k, _no_standoff(k, cfg, bool(clear_ok[k]))))
            cell_time.append(0.0)
            phase_time.append(np.zeros(len(PHASES)))
            if progress is not None:
                progress(progress_after(k, n, rows, failures, 0.0))
            continue
        begin = robot.time()
        run.phases.begin()
        try:
            reading, height = run.probe(k, q_clear[k], q_stand[k])
            rows.append((k, int(plate_index[k]), reading, height))
            run.predictor.add(reading.q_read + offsets, int(plate_index[k]), height)
            run.depart()
        except ProbingError as exc:
            failures.append(PoseFailure(k, exc))
            try:
                run.retract_to_clearance()
            except RobotError as robot_exc:
                aborted = robot_exc
        except RobotError as exc:
            aborted = exc
        if aborted is not None:
            failures.append(PoseFailure(k, aborted))
            second = run.recover()
            if second is not None:
                failures.append(PoseFailure(k, second))
        try:
            run.phases.lap(
                "retract"
            )  # the retract after the touch, or the recovery after a failure
            cell_time.append(robot.time() - begin)
            phase_time.append(run.phases.times.copy())
        except RobotConnectionLost:
            cell_time.append(float("nan"))
            phase_time.append(np.full(len(PHASES), np.nan))
        if progress is not None:
            progress(
                progress_after(k, n, rows, failures, cell_time[-1], _just_recorded(run, rows, k))
            )
        if aborted is not None:
            break
    return build_result(setup, rows, offsets, (cell_time, phase_time), failures, aborted)


def _no_standoff(k: int, cfg: ProbingConfig, clearance_reached: bool) -> IKFailed:
    """Return the error of pose ``k`` that has no stand-off or clearance configuration."""
    distance = cfg.standoff if clearance_reached else cfg.clearance
    return IKFailed(
        f"pose {k}: no configuration {distance * 1e3:.0f} mm above the contact with its "
        "orientation, inside the joint limits"
    )


def _just_recorded(
    run: _Run, rows: list[tuple[int, int, ContactReading, float]], k: int
) -> tuple[int, ContactReading, np.ndarray] | None:
    """Return (plate, reading, flange wrench) of the contact pose ``k`` just made, if any."""
    if not rows or rows[-1][0] != k:
        return None
    _, plate, reading, _ = rows[-1]
    wrench = wrench_in_flange(
        run.setup, reading.q_read[None, :] + run.offsets, reading.wrench[None, :]
    )
    return plate, reading, wrench[0]
