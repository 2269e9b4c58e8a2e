"""The autonomy bench's figures: a policy's outcome over shifts, its table and its targets.

:mod:`bench.autonomy` runs the policies; this module adds up what they did
(:class:`Outcome`) and prints it (:func:`table`, :func:`targets`).
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

from service.scheduling.budget import SHIFT

__all__ = [
    "ZERO",
    "Outcome",
    "at_equal_time",
    "matched_budgets",
    "over_streams",
    "table",
    "targets",
]


@dataclass(frozen=True, kw_only=True)
class Outcome:
    """A policy's figures over some shifts (seconds, counts)."""

    production_s: float
    out_of_tolerance_s: float
    calibrations: int
    checks: int
    cell_time_s: float  # the runs' probing time
    robot_s: float  # the time the runs hold the robot (probing and overheads)
    overlaps: int
    wall_s: float
    calm_production_s: float = 0.0  # in shifts without a knock
    calm_out_of_tolerance_s: float = 0.0

    def __add__(self, other: Outcome) -> Outcome:
        return Outcome(
            **{k: getattr(self, k) + getattr(other, k) for k in self.__dataclass_fields__}
        )

    @property
    def share(self) -> float:
        """Out-of-tolerance share of production time."""
        return self.out_of_tolerance_s / self.production_s if self.production_s else 0.0

    @property
    def calm_share(self) -> float:
        """Out-of-tolerance share of production time in the shifts without a knock."""
        if not self.calm_production_s:
            return 0.0
        return self.calm_out_of_tolerance_s / self.calm_production_s


ZERO = Outcome(
    production_s=0.0,
    out_of_tolerance_s=0.0,
    calibrations=0,
    checks=0,
    cell_time_s=0.0,
    robot_s=0.0,
    overlaps=0,
    wall_s=0.0,
)


# -- the windows seen from now ----------------------------------------------------
def table(rows: dict[str, Outcome], shifts: int) -> str:
    """Return the figures as a text table."""
    head = (
        f"{'policy':<18} {'out of tol.':>11} {'no knock':>9} {'calib.':>7} {'checks':>7} "
        f"{'cell time':>10} {'robot':>7} {'overlaps':>8} {'wall':>7}"
    )
    lines = [
        head,
        f"{'':<18} {'% of prod.':>11} {'% of prod':>9} {'':>7} {'':>7} {'h':>10} {'h':>7} "
        f"{'':>8} {'s':>7}",
    ]
    for name, o in rows.items():
        lines.append(
            f"{name:<18} {100 * o.share:>10.2f}% {100 * o.calm_share:>8.2f}% "
            f"{o.calibrations:>7d} {o.checks:>7d} "
            f"{o.cell_time_s / 3600:>10.2f} {o.robot_s / 3600:>7.2f} {o.overlaps:>8d} "
            f"{o.wall_s:>7.1f}"
        )
    production_h = next(iter(rows.values())).production_s / 3600
    lines.append(f"({shifts} shifts, {production_h:.0f} h of production)")
    return "\n".join(lines)


def targets(rows: dict[str, Outcome], baselines: tuple[str, ...]) -> list[str]:
    """Return the target lines, MET or MISSED with the figure (``baselines``: the rows (a)-(c))."""
    ours, best = rows["this policy"], rows["oracle"]
    verdict = lambda ok: "MET" if ok else "MISSED"  # noqa: E731
    lines = [
        f"out of tolerance < 1 % of production: {verdict(ours.share < 0.01)} "
        f"({100 * ours.share:.2f} %)",
        "calibrations <= 1.2x the oracle's: "
        f"{verdict(ours.calibrations <= 1.2 * best.calibrations)} "
        f"({ours.calibrations} vs {best.calibrations}: "
        f"{ours.calibrations / max(best.calibrations, 1):.2f}x)",
        f"no overlaps: {verdict(ours.overlaps == 0)} ({ours.overlaps})",
    ]
    blind = rows["no hazard"]
    lines.append(
        f"(the hazard: {100 * ours.share:.2f} % vs {100 * blind.share:.2f} % without it, "
        f"{ours.checks} checks vs {blind.checks}, {ours.calibrations} calibrations vs "
        f"{blind.calibrations}, robot time {ours.robot_s / 3600:.2f} h vs "
        f"{blind.robot_s / 3600:.2f} h)"
    )
    for name in baselines:
        base = rows[name]
        better = ours.share < base.share
        cheaper = ours.robot_s <= base.robot_s
        lines.append(
            f"better than {name} at equal or lower cell time: {verdict(better and cheaper)} "
            f"({100 * ours.share:.2f} % vs {100 * base.share:.2f} %, "
            f"robot time {ours.robot_s / 3600:.2f} h vs {base.robot_s / 3600:.2f} h)"
        )
    return lines


def matched_budgets(
    rows: dict[str, Outcome], baselines: list[str], robots: int
) -> dict[str, float]:
    """Return, per baseline, a row name and the budget share that spends its robot time.

    Each of the ``robots`` starts with a full bucket, the cap (8 h of jobs'
    worth; :meth:`bench.autonomy_emulation.EmulatedRobot.budget`), and earns
    the share of its job time: at most ``share x (production + robots x 8
    h)`` in all, which the share makes the baseline's robot time over the
    same shifts.
    """
    saved_s = robots * SHIFT.total_seconds()
    return {
        f"this @ {name[:3]} time": rows[name].robot_s / (rows[name].production_s + saved_s)
        for name in baselines
        if rows[name].robot_s > 0 and rows[name].production_s > 0
    }


def at_equal_time(
    rows: dict[str, Outcome],
    budgeted: dict[str, Outcome],
    matched: dict[str, float],
    shifts: int,
) -> str:
    """Return this policy held to each baseline's robot time: its table and the target lines."""
    lines = [
        "",
        "this policy with each baseline's robot time as its budget (a share of job time):",
        table(budgeted, shifts),
    ]
    verdict = lambda ok: "MET" if ok else "MISSED"  # noqa: E731
    for (name, ours), share in zip(budgeted.items(), matched.values(), strict=True):
        base = rows[next(b for b in rows if name == f"this @ {b[:3]} time")]
        ok = ours.share < base.share and ours.robot_s <= base.robot_s
        lines.append(
            f"better than {name[7:10]} at its cell time (budget {100 * share:.2f} % of job time): "
            f"{verdict(ok)} ({100 * ours.share:.2f} % vs {100 * base.share:.2f} %, robot time "
            f"{ours.robot_s / 3600:.2f} h vs {base.robot_s / 3600:.2f} h)"
        )
    return "\n".join(lines)


def over_streams(name: str, pairs: list[tuple[Outcome, Outcome]]) -> str:
    """Return ``name`` against this policy at its robot time over noise streams, with their spread.

    ``pairs``: (the baseline, this policy with the matched budget) on each
    stream of the same shifts. The difference is paired (the same stream on
    both sides); its standard error is the spread of the differences over
    the root of the streams. Better or worse when the mean difference is
    more than two standard errors from zero, else not resolved.
    """
    n = len(pairs)
    if n < 2:
        raise ValueError(f"a spread needs at least two streams, got {n}")
    base = [100 * b.share for b, _ in pairs]
    ours = [100 * o.share for _, o in pairs]
    diff = [o - b for b, o in zip(base, ours, strict=True)]
    se = statistics.stdev(diff) / math.sqrt(n)
    mean = statistics.fmean(diff)
    word = "better" if mean + 2 * se < 0 else "worse" if mean - 2 * se > 0 else "not resolved"
    hours = lambda k: statistics.fmean(p[k].robot_s for p in pairs) / 3600  # noqa: E731
    each = ", ".join(f"{b:.2f} / {o:.2f}" for b, o in zip(base, ours, strict=True))
    return (
        f"{name} vs this policy at its time, {n} noise streams (baseline / ours, %): {each}\n"
        f"  mean {statistics.fmean(base):.2f} % vs {statistics.fmean(ours):.2f} % "
        f"(robot time {hours(0):.2f} h vs {hours(1):.2f} h); "
        f"ours - baseline {mean:+.2f} +- {se:.2f} pp (standard error): {word}"
    )
