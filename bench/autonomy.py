"""The autonomous service's policy against three baselines and an oracle, on 100 seeded shifts.

    .venv/bin/python -m bench.autonomy [--shifts 100] [--per-robot 10] [--physics 3]
        [--risk 0.05] [--check-every-h 4] [--check-band 0.25] [--policies NAME,...]
        [--first-seed 0] [--streams 1] [--exact-time] [--budget-percent B] [--budget-risk 0.5]

(``--risk``, ``--check-every-h``, ``--check-band``: the policy's ``risk``,
``check_every`` and ``check_band``, for a sensitivity run; the defaults are
the service's. ``--policies``: run only these rows, e.g. ``"this
policy,oracle"`` for a risk sweep; the targets are printed when every row
they compare ran. ``--first-seed K``: shifts K..K+99 instead of 0..99, to
see how much of a difference between two runs is the seeds'. The physics
subset runs with ``--risk``; its ``check_band`` and ``check_every`` are the
service's. ``--streams N``: the comparison at each baseline's robot time
again on N - 1 more noise streams of the same shifts (each row draws
its own contact noise and calibration residuals; the budget matched on
each stream), printed with the paired difference and its standard error.
``--exact-time``: each budget found by up to three runs so that it spends
the baseline's robot time, not only at most that (the bucket's cap leaves
some unspent). ``--budget-risk``: with a budget, the level a calibration
is due at with an empty bucket (:func:`service.scheduling.policy.due_risk`);
``--budget-risk`` equal to ``--risk`` judges it at the risk alone.)

Every shift (seed k, 8 h) has a random plan (jobs of 20-90 min with gaps of
1-40 min, a gap at the shift's start and end) and a random drift (a thermal
warm-up towards a plateau of up to 1 mrad a joint with tau 45-80 min, a walk
of 3e-7..3e-6 rad/sqrt(s), 0-2 knocks of 2-8 mrad on a random joint at a
random time). The shifts are run as robots of ``--per-robot`` consecutive
shifts (10 robots x 10 shifts by default; shift k of a robot starts 24 h
after shift k - 1): each robot's true error, drift filter (its learned walk),
pending requests, last check and flagged knocks are carried from one shift
to the next over a night with a power cycle
(:meth:`bench.autonomy_emulation.EmulatedRobot.next_shift`), so what a robot
learns shows. On the same shifts, in the same run:

- **this policy**: :func:`service.scheduling.policy.decide`, fed as the daemon feeds
  it (:func:`service.runs.policy_view.scheduling_state` from the drift filter,
  the idle windows from now on, the forced requests, the measured seconds per
  contact), decided at every window's start, at a booked start and after
  every run (the daemon's ticks see nothing new in between); its curves
  carry the knock hazard (:mod:`monitors.knock_hazard`: the default prior,
  one knock in 40 h, updated by the robot's flagged knocks over its
  exposure since its first shift's eve: the time of its shifts, nights not
  counted, as the daemon counts its stored plans' horizons);
- **no hazard**: the same policy without the knock hazard (the curves of
  the drift filter alone), to measure what the hazard changes;
- **no new curves**: the same policy without its curves after a check and
  after a calibration (the rules before the check-first refinement of issue
  9, with the cold window's late calibration), to show what they change;
- baselines: (a) calibrate at every shift start; (b) calibrate in the first
  window after each 2 h of job time; (c) check in every window at least an
  hour after the last check or calibration, and calibrate (at once when the
  window holds it, else in the next that does) when the monitor's estimated
  TCP error after the check is over the threshold;
- **oracle**: knows the true error; calibrates in the last window that holds
  a calibration and ends before the true error crosses the threshold in
  production, as late in it as the calibration fits (when no calibration
  before the crossing could prevent it, a knock in the job, in the first
  window after it): the fewest calibrations, and the floor of the
  out-of-tolerance time (a knock in a job stays until the next window).

Every run starts only when the scheduler's estimate (margin included) fits
before its window's deadline (end minus the safe-stop time), for every
policy. Contacts are emulated (bench/autonomy_emulation.py's docstring says
how). ``--physics N`` runs the first N shifts of this policy through
``service.demo.shift.run_shift`` (the real daemon, store and MuJoCo arm) and
prints its row beside the emulation's for those shifts, each run as a
robot's first shift on both sides (the physics shift carries nothing over
a night).

Columns: out-of-tolerance share of production time (the true RMS TCP error
over the working volume above the threshold, 0.5 mm, judged every 30 s), the
same over the shifts without a knock of their own only (a knock of an earlier
shift not yet corrected carries into them), calibrations, checks, cell time
of checks and calibrations (their probing, as the store's ``cell_time_s``)
[h], the time they hold the robot (the probing and the overheads: connect,
tare, solve) [h], runs that overlap a job, wall time [s]. Then the targets,
MET or MISSED with the figure (their cell time: the robot time).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np

from bench.autonomy_args import parser
from bench.autonomy_emulation import (
    GRID_S,
    Cell,
    EmulatedRobot,
    Shift,
    build_cell,
    random_shift,
)
from bench.autonomy_physics import physics_outcome
from bench.autonomy_report import (
    ZERO,
    Outcome,
    at_equal_time,
    matched_budgets,
    over_streams,
    table,
    targets,
)
from monitors.accuracy import current_error
from monitors.knock_hazard import DEFAULT_PRIOR
from service.config.settings import DEFAULT_THRESHOLD_MM
from service.runs.policy_view import scheduling_state
from service.scheduling.config import SchedulerConfig
from service.scheduling.durations import durations, seconds_per_contact
from service.scheduling.plan import Window
from service.scheduling.policy import decide

T0 = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)
THRESHOLD_M = DEFAULT_THRESHOLD_MM * 1e-3
POLICIES = (
    "this policy",
    "no hazard",
    "no new curves",
    "(a) shift start",
    "(b) every 2 h",
    "(c) check > thr",
    "oracle",
)
# What a policy does at ``now``: run a kind now, or wait until a time (None: nothing more).
Action = tuple[str | None, datetime | None]
# --exact-time: runs to find the budget that spends a baseline's robot time, how
# close under it is close enough, and how far under the target to aim after a run over it.
EXACT_TRIES, EXACT_WITHIN, EXACT_UNDER = 3, 0.003, 0.998


def _open(robot: EmulatedRobot, now: datetime) -> Window | None:
    """Return the window ``now`` is in, if any."""
    return next((w for w in robot.shift.windows if w.start <= now < w.end), None)


def _fits(robot: EmulatedRobot, now: datetime, kind: str) -> bool:
    """Return whether a ``kind`` run booked at the scheduler's estimate fits from ``now``."""
    window = _open(robot, now)
    config = robot.cell.scheduler
    if window is None:
        return False
    booked = durations(seconds_per_contact(robot.measured), config).of(kind)
    return now + booked <= window.end - timedelta(seconds=config.stop_s)


def _next_start(robot: EmulatedRobot, now: datetime) -> datetime | None:
    """Return the next window start after ``now`` (None: none left)."""
    return next((w.start for w in robot.shift.windows if w.start > now), None)


# -- the policies -------------------------------------------------------------------
def this_policy(
    robot: EmulatedRobot, now: datetime, *, settle: bool = True, hazard: bool = True
) -> Action:
    """Return what the policy (:func:`~service.scheduling.policy.decide`) does at ``now``."""
    cell, shift = robot.cell, robot.shift
    exposure = robot.exposure()
    state = scheduling_state(
        robot.filt,
        cell.metric,
        THRESHOLD_M,
        last_check=robot.last_check,
        durations=durations(seconds_per_contact(robot.measured), cell.scheduler),
        check=cell.check if settle else None,
        calibration_covariance=cell.design.covariance if settle else None,
        knock=DEFAULT_PRIOR.exposed(robot.knocks, exposure(robot.added, now), exposure)
        if hazard
        else None,
    )
    budget = robot.budget(now)
    if budget is not None:
        state = replace(state, budget=budget)
    windows = [w for w in shift.windows if w.end > now]
    decision = decide(now, state, windows, robot.forced, cell.scheduler, horizon_end=shift.end)
    if decision.kind is not None and decision.start is not None and decision.start <= now:
        return decision.kind, None
    later = [t for t in (decision.start, _next_start(robot, now)) if t is not None and t > now]
    return None, min(later) if later else None


def without_hazard(robot: EmulatedRobot, now: datetime) -> Action:
    """Return :func:`this_policy` without the knock hazard in its curves."""
    return this_policy(robot, now, hazard=False)


def without_curves(robot: EmulatedRobot, now: datetime) -> Action:
    """Return :func:`this_policy` without the hazard and the curves after a check or calibration."""
    return this_policy(robot, now, settle=False, hazard=False)


def at_shift_start(robot: EmulatedRobot, now: datetime) -> Action:
    """Baseline (a): one calibration, in the first window that holds it."""
    if any(r.kind == "calibration" for r in robot.runs):
        return None, None
    return ("calibration", None) if _fits(robot, now, "calibration") else (None, _next(robot, now))


def every_two_hours(robot: EmulatedRobot, now: datetime) -> Action:
    """Baseline (b): calibrate in the first window after each 2 h of job time."""
    since = max([r.end for r in robot.runs if r.kind == "calibration"] + [robot.shift.start])
    worked = sum(
        (min(j.end, now) - max(j.start, since)).total_seconds()
        for j in robot.shift.plan.jobs
        if j.end > since and j.start < now
    )
    if worked >= 2 * 3600.0 and _fits(robot, now, "calibration"):
        return "calibration", None
    return None, _next(robot, now)


def check_over_threshold(robot: EmulatedRobot, now: datetime) -> Action:
    """Baseline (c): hourly checks in the windows; calibrate when a check reads over."""
    last = robot.runs[-1] if robot.runs else None
    read_over = (
        last is not None
        and last.kind == "check"
        and current_error(robot.filt, robot.cell.metric).rms_m > THRESHOLD_M
    )
    if read_over:
        if _fits(robot, now, "calibration"):
            return "calibration", None
        return None, _next(robot, now)
    if now - robot.last_check >= timedelta(hours=1) and _fits(robot, now, "check"):
        return "check", None
    return None, _next(robot, now)


def oracle(robot: EmulatedRobot, now: datetime) -> Action:
    """The oracle: calibrate as late as fits in the last window before the true crossing."""
    shift, cell = robot.shift, robot.cell
    rel = (now - shift.start).total_seconds()
    over = np.flatnonzero(shift.in_job & (robot.true_error() > THRESHOLD_M) & (shift.grid_s >= rel))
    if not len(over):
        return None, None
    crossing = shift.start + timedelta(seconds=float(shift.grid_s[over[0]]))
    duration = durations(seconds_per_contact(robot.measured), cell.scheduler).calibration
    stop = timedelta(seconds=cell.scheduler.stop_s)
    latest = {w.start: w.end - stop - duration for w in shift.windows}
    usable = [w for w in shift.windows if latest[w.start] >= max(w.start, now)]
    in_time = [w for w in usable if w.end <= crossing]
    if in_time and _prevents(robot, latest[in_time[-1].start], crossing):
        target = in_time[-1]
    else:  # a knock (or a drift no calibration before it stops): the first window after
        target = next((w for w in usable if w.start >= crossing), None)
        if target is None:
            return None, None
    at = latest[target.start]  # it knows the truth: the later, the more drift absorbed
    if at <= now < target.end:
        return "calibration", None
    return None, max(at, now + timedelta(seconds=1))


def _prevents(robot: EmulatedRobot, start: datetime, crossing: datetime) -> bool:
    """Return whether a calibration from ``start`` keeps the true error under at ``crossing``."""
    end = start + robot.duration("calibration")
    e = robot.shift.true_at(crossing) - robot.shift.true_at(end)
    return float(np.sqrt(e @ robot.cell.metric @ e)) <= THRESHOLD_M


def _next(robot: EmulatedRobot, now: datetime) -> datetime | None:
    """Return the next moment a window-driven baseline looks again: the next window's start."""
    return _next_start(robot, now)


POLICY: dict[str, Callable[[EmulatedRobot, datetime], Action]] = dict(
    zip(
        POLICIES,
        (
            this_policy,
            without_hazard,
            without_curves,
            at_shift_start,
            every_two_hours,
            check_over_threshold,
            oracle,
        ),
        strict=True,
    )
)


# -- one shift --------------------------------------------------------------------
def run(policy: str, cell: Cell, shift: Shift) -> Outcome:
    """Return ``policy``'s outcome on ``shift`` alone (a robot's first shift)."""
    return run_robot(policy, cell, [shift])


def run_robot(
    policy: str,
    cell: Cell,
    shifts: list[Shift],
    *,
    budget_share: float | None = None,
    stream: int = 0,
) -> Outcome:
    """Return ``policy``'s outcome on one robot's consecutive ``shifts`` (its own noise stream).

    ``budget_share``: the robot's cell-time budget, a share of its job time
    (:mod:`service.scheduling.budget`). ``stream``: which noise stream (the contacts'
    noise, the calibrations' residual errors) of the same shifts; 0 is the
    table's.
    """
    key = [shifts[0].seed, POLICIES.index(policy)] + ([stream] if stream else [])
    rng = np.random.default_rng(key)
    robot = EmulatedRobot(cell, shifts[0], rng, budget_share=budget_share)
    total = ZERO
    for k, shift in enumerate(shifts):
        if k:
            robot.next_shift(shift)
        total = total + _shift(policy, robot)
    return total


def _shift(policy: str, robot: EmulatedRobot) -> Outcome:
    """Run ``policy`` over the robot's current shift; return its outcome."""
    started = time.perf_counter()
    shift = robot.shift
    choose = POLICY[policy]
    now: datetime | None = shift.start
    while now is not None and now < shift.end:
        kind, until = choose(robot, now)
        if kind is None:
            now = until if until is not None and until > now else None
            continue
        start = now
        if kind == "check":
            robot.check(start)
        else:
            robot.calibrate(start)
        now = start + robot.duration(kind)
    error = robot.true_error()
    production_s = float(np.sum(shift.in_job)) * GRID_S
    out_s = float(np.sum(shift.in_job & (error > THRESHOLD_M))) * GRID_S
    calm = not shift.drift.knocks
    return Outcome(
        production_s=production_s,
        out_of_tolerance_s=out_s,
        calm_production_s=production_s if calm else 0.0,
        calm_out_of_tolerance_s=out_s if calm else 0.0,
        calibrations=sum(r.kind == "calibration" for r in robot.runs),
        checks=sum(r.kind == "check" for r in robot.runs),
        cell_time_s=sum(r.cell_time_s for r in robot.runs),
        robot_s=sum((r.end - r.start).total_seconds() for r in robot.runs),
        overlaps=robot.overlaps(),
        wall_s=time.perf_counter() - started,
    )


def at_robot_time(
    cell: Cell,
    robots: list[list[Shift]],
    target_s: float,
    share: float,
    *,
    stream: int = 0,
    exact: bool = False,
) -> tuple[float, Outcome]:
    """Return (share, this policy's outcome) with a budget of ``share``, at most ``target_s``.

    ``share`` spends at most ``target_s`` of robot time
    (:func:`bench.autonomy_report.matched_budgets`); the bucket's cap leaves
    some of it unspent. ``exact``: up to :data:`EXACT_TRIES` runs, each share
    scaled by the target over what the last one spent (a little under it
    when the last one spent more), and the run that spent the most without
    passing ``target_s`` is kept: equal robot time, not only at most.
    """
    runs = []
    for _ in range(EXACT_TRIES if exact else 1):
        ours = sum(
            (run_robot("this policy", cell, r, budget_share=share, stream=stream) for r in robots),
            ZERO,
        )
        runs.append((share, ours))
        if ours.robot_s <= target_s and ours.robot_s >= (1 - EXACT_WITHIN) * target_s:
            break
        share *= target_s / ours.robot_s * (EXACT_UNDER if ours.robot_s > target_s else 1.0)
    within = [run for run in runs if run[1].robot_s <= target_s]
    return max(within, key=lambda run: run[1].robot_s) if within else runs[0]


def equal_time(
    rows: dict[str, Outcome],
    cell: Cell,
    robots: list[list[Shift]],
    baselines: list[str],
    streams: int,
    *,
    exact: bool = False,
) -> str:
    """Return this policy at each baseline's robot time: the table's stream, then ``streams``."""
    matched = matched_budgets(rows, baselines, len(robots))
    if not matched:
        return ""
    budgeted, shares = {}, {}
    for name, share in matched.items():
        base = next(b for b in baselines if name == f"this @ {b[:3]} time")
        shares[name], budgeted[name] = at_robot_time(
            cell, robots, rows[base].robot_s, share, exact=exact
        )
    lines = [at_equal_time(rows, budgeted, shares, sum(len(r) for r in robots))]
    if streams > 1:
        more = equal_time_streams(cell, robots, baselines, range(1, streams), exact=exact)
        for name, pairs in more.items():
            first = (rows[name], budgeted[f"this @ {name[:3]} time"])
            lines.append(over_streams(name, [first, *pairs]))
    return "\n".join(lines)


def equal_time_streams(
    cell: Cell,
    robots: list[list[Shift]],
    baselines: list[str],
    streams: range,
    *,
    exact: bool = False,
) -> dict[str, list[tuple[Outcome, Outcome]]]:
    """Return, per baseline, (baseline, this policy at its robot time) on each noise stream.

    The budget is matched on each stream to that stream's baseline
    (:func:`at_robot_time`).
    """
    pairs: dict[str, list[tuple[Outcome, Outcome]]] = {name: [] for name in baselines}
    for stream in streams:
        for name in baselines:
            base = sum((run_robot(name, cell, r, stream=stream) for r in robots), ZERO)
            (share,) = matched_budgets({name: base}, [name], len(robots)).values()
            _, ours = at_robot_time(cell, robots, base.robot_s, share, stream=stream, exact=exact)
            pairs[name].append((base, ours))
    return pairs


def physics(shifts: list[Shift], cell: Cell) -> str:
    """Return the physics subset's row beside the emulation's (service.demo.shift.run_shift)."""
    fast = sum((run("this policy", cell, shift) for shift in shifts), ZERO)
    full = sum((physics_outcome(shift, cell, THRESHOLD_M) for shift in shifts), ZERO)
    return table({"this policy": fast, "physics": full}, len(shifts))


def main(argv: list[str] | None = None) -> None:
    """Run the bench and print the table, the targets and the physics subset."""
    parse = parser(__doc__.splitlines()[0], POLICIES)
    args = parse.parse_args(argv)
    unknown = [name for name in args.policies if name not in POLICIES]
    if unknown:
        parse.error(f"--policies: unknown {unknown}; the rows are {', '.join(POLICIES)}")
    started = time.perf_counter()
    every = timedelta(hours=args.check_every_h)
    config = SchedulerConfig(
        risk=args.risk,
        check_every=every,
        check_band=args.check_band,
        budget_risk=args.budget_risk,
    )
    cell = build_cell(config)
    seeds = range(args.first_seed, args.first_seed + args.shifts)
    shifts = [random_shift(k, T0 + timedelta(days=k), cell) for k in seeds]
    if args.per_robot < 1:
        parse.error("--per-robot must be at least 1")
    if args.streams < 1:
        parse.error("--streams must be at least 1")
    robots = [shifts[k : k + args.per_robot] for k in range(0, len(shifts), args.per_robot)]
    chosen = [name for name in POLICIES if name in args.policies]
    rows = {name: ZERO for name in chosen}
    share = None if args.budget_percent is None else args.budget_percent / 100.0
    for robot in robots:
        for name in chosen:
            given = share if name == "this policy" else None
            rows[name] = rows[name] + run_robot(name, cell, robot, budget_share=given)
    print(
        f"risk {config.risk:g}, check_band {config.check_band:g}, check_every {every}, "
        f"budget_risk {config.budget_risk:g}"
    )
    if share is not None:
        print(f"this policy with a budget of {args.budget_percent:g} % of job time")
    print(table(rows, len(shifts)))
    if chosen == list(POLICIES):
        print("\n".join(targets(rows, POLICIES[3:6])))
    if "this policy" in chosen and share is None:
        baselines = [n for n in POLICIES[3:6] if n in chosen]
        compared = equal_time(rows, cell, robots, baselines, args.streams, exact=args.exact_time)
        if compared:
            print(compared)
    if args.physics > 0 and "this policy" in chosen:
        print(physics(shifts[: args.physics], cell))
    print(f"bench wall time {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
