"""A robot's cell-time budget: a share of its production time, saved up to a cap.

Cell time is what the factory pays, so a cell can cap what zerocal takes of
it: ``[robots.NAME] budget_percent`` in the service config, the share of
planned job time the service may spend on runs of its own, and
``budget_cap_min``, how much unspent budget it may save (default: one 8-hour
shift's worth). A token bucket: every second of a planned job earns
``share`` seconds, up to the cap; a run takes its robot time when it
starts. So the service spends in proportion to production, a quiet day
saves for a busy one, and over any span it takes at most the cap plus the
share of the production in it.

The budget covers every run the service starts on its own (the policy's
checks and calibrations, the monitor's calibration after a knock); a
person's request (an operator's, a controller's report) is outside it and
spends nothing of it. A run fits when the level at its start holds its
expected robot time: the median robot time of the robot's recent runs of
its kind (:func:`typical`), its estimate without the booking's margin until
one is measured. A check needs a calibration's worth more: a check that
spends the calibration it would call for helps nobody.

:func:`replay` computes the level from the history (the daemon replays the
last :data:`LOOKBACK` from a full bucket, the bench a robot's whole life);
:func:`service.scheduling.policy.decide` applies it last: a calibration the level
does not hold yet moves to the first window where it does (an alert when
none does), and a check that does not fit is dropped. A budget that holds
only one calibration up to the horizon (:meth:`Budget.scarce`) places it
where it keeps the most production in tolerance (:mod:`service.scheduling.placement`).
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta

from calibration.errors import InputError
from service.scheduling.config import SOURCE
from service.scheduling.durations import Durations

__all__ = ["LOOKBACK", "SHIFT", "Budget", "replay", "typical"]

SHIFT = timedelta(hours=8)  # the default cap: one shift's worth of budget
LOOKBACK = timedelta(days=7)  # the history the daemon replays, from a full bucket
Interval = tuple[datetime, datetime]


def _earned(jobs: Sequence[Interval], start: datetime, end: datetime) -> float:
    """Return the job seconds in ``[start, end)``."""
    return sum(
        max(0.0, (min(b, end) - max(a, start)).total_seconds()) for a, b in jobs if b > start
    )


def replay(
    share: float,
    cap: timedelta,
    *,
    start: datetime,
    level: timedelta,
    jobs: Sequence[Interval],
    runs: Sequence[tuple[datetime, timedelta]],
    until: datetime,
) -> timedelta:
    """Return the bucket's level at ``until``, from ``level`` at ``start``.

    The ``jobs`` earn ``share`` of their time, the ``runs`` ((start, robot
    time), the service's own) spend theirs, the level is capped at ``cap``.
    A run may take the level below zero (it ran longer than expected); the
    jobs earn it back.
    """
    cap_s, now, value = cap.total_seconds(), start, min(level, cap).total_seconds()
    for at, held in sorted(r for r in runs if start <= r[0] < until):
        value = min(cap_s, value + share * _earned(jobs, now, at)) - held.total_seconds()
        now = at
    return timedelta(seconds=min(cap_s, value + share * _earned(jobs, now, until)))


@dataclass(frozen=True, kw_only=True)
class Budget:
    """The bucket at ``at``: its ``level``, the ``jobs`` that fill it from then on.

    ``share`` of job time earned, ``cap`` the most it holds; ``expected``: a
    check's and a calibration's expected robot time (:func:`typical`).
    """

    share: float
    cap: timedelta
    level: timedelta
    at: datetime
    jobs: Sequence[Interval]
    expected: Durations

    def __post_init__(self) -> None:
        if not 0 < self.share <= 1:
            raise InputError(SOURCE, f"a budget's share must be in (0, 1], got {self.share!r}")
        if self.cap <= timedelta(0):
            raise InputError(SOURCE, f"a budget's cap must be positive, got {self.cap}")

    def level_at(self, t: datetime) -> timedelta:
        """Return the level at ``t`` (from ``at``: the jobs earn, nothing is spent)."""
        if t <= self.at:
            return self.level
        earned = self.share * _earned(self.jobs, self.at, t)
        return min(self.cap, self.level + timedelta(seconds=earned))

    def fill(self, t: datetime) -> float:
        """Return the level at ``t`` as a share of the cap, in [0, 1]."""
        return min(1.0, max(0.0, self.level_at(t) / self.cap))

    def describe_fill(self, t: datetime) -> str:
        """Return the bucket's fill at ``t`` in words."""
        return f"budget's bucket {100.0 * self.fill(t):.0f} % full"

    def due_risk(self, t: datetime, risk: float, empty_risk: float) -> float:
        """Return the probability over which a calibration is due at ``t``.

        It rises as the bucket empties: ``risk^f x empty_risk^(1 - f)``, ``f``
        the fill (:meth:`fill`), from ``risk`` when full (what is not spent
        is lost to the cap) to ``empty_risk`` when empty (a calibration only
        when the robot is likely over). Never below ``risk``.
        """
        if empty_risk <= risk:
            return risk
        f = self.fill(t)
        return risk**f * empty_risk ** (1.0 - f)

    def need(self, kind: str) -> timedelta:
        """Return what a ``kind`` run must find: a check needs a calibration's worth more."""
        if kind == "check":
            return self.expected.check + self.expected.calibration
        return self.expected.calibration

    def holds(self, kind: str, t: datetime) -> bool:
        """Return whether a ``kind`` run starting at ``t`` fits in the budget."""
        return self.level_at(t) >= self.need(kind)

    def scarce(self, until: datetime) -> bool:
        """Return whether the level by ``until``, nothing spent, holds fewer than two calibrations.

        Then the one it holds is placed where it keeps the most production in
        tolerance (:mod:`service.scheduling.placement`), not when the risk passes its level.
        """
        return self.level_at(until) < 2 * self.need("calibration")

    def earliest(self, kind: str, t: datetime) -> datetime | None:
        """Return the first moment from ``t`` on when a ``kind`` run fits.

        None: not within the jobs known, or never (the cap is less than the need).
        """
        need = self.need(kind)
        if need > self.cap:
            return None
        if self.holds(kind, t):
            return t
        missing = (need - self.level_at(t)).total_seconds() / self.share  # job seconds to earn
        for a, b in sorted(self.jobs):
            a = max(a, t)
            if b <= a:
                continue
            span = (b - a).total_seconds()
            if span >= missing:
                return a + timedelta(seconds=missing)
            missing -= span
        return None

    def describe(self, t: datetime) -> str:
        """Return the budget's state at ``t`` in words, for a decision's reason."""
        return (
            f"budget of {100 * self.share:g} % of job time (cap {_min(self.cap)} min): "
            f"{_min(self.level_at(t))} min saved"
        )


def _min(d: timedelta) -> str:
    return f"{d.total_seconds() / 60.0:.1f}"


def typical(runs: Sequence[tuple[str, timedelta]], estimate: Durations) -> Durations:
    """Return the median robot time of ``runs`` ((kind, robot time)) per kind, else ``estimate``.

    ``estimate``: what the robot's runs are estimated to take, without the
    booking's margin (:func:`service.scheduling.durations.expected_durations`).
    """

    def of(kind: str) -> timedelta:
        times = [d.total_seconds() for k, d in runs if k == kind and d > timedelta(0)]
        return timedelta(seconds=statistics.median(times)) if times else estimate.of(kind)

    return Durations(check=of("check"), calibration=of("calibration"))
