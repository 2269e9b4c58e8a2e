"""How long a check and a calibration take: the time the scheduler books for them.

``(contacts x seconds per contact + overhead) x (1 + margin_fraction) +
margin_s`` (:func:`estimate_duration`), the seconds per contact the median of
the robot's earlier runs' ``cell_time_s / contacts``
(:func:`seconds_per_contact`; :data:`DEFAULT_SECONDS_PER_CONTACT` until a run
is measured). The default margin (:class:`service.scheduling.config.SchedulerConfig`)
is 20 % + 10 s.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass, replace
from datetime import timedelta

from calibration.errors import InputError
from service.scheduling.config import SOURCE, SchedulerConfig

__all__ = [
    "DEFAULT_SECONDS_PER_CONTACT",
    "Durations",
    "durations",
    "estimate_duration",
    "expected_durations",
    "seconds_per_contact",
]

DEFAULT_SECONDS_PER_CONTACT = 4.6  # [s] a UR5's contact with its transit, until measured


@dataclass(frozen=True, kw_only=True)
class Durations:
    """The estimated robot time of a check and of a calibration, margin included."""

    check: timedelta
    calibration: timedelta

    def of(self, kind: str) -> timedelta:
        """Return the duration of ``kind`` ("check" or "calibration")."""
        return self.check if kind == "check" else self.calibration


def seconds_per_contact(runs: Sequence[tuple[float | None, int]]) -> float:
    """Return the median robot seconds per contact of ``runs`` ((cell_time_s, contacts) pairs).

    Runs without a measured time or without contacts are left out; with none
    left, :data:`DEFAULT_SECONDS_PER_CONTACT`.
    """
    rates = [t / n for t, n in runs if t is not None and n > 0 and t >= 0]
    return statistics.median(rates) if rates else DEFAULT_SECONDS_PER_CONTACT


def estimate_duration(
    contacts: int, per_contact_s: float, overhead_s: float, config: SchedulerConfig
) -> timedelta:
    """Return the time to book for ``contacts`` contacts: measured rate, overhead, margin."""
    if contacts < 1 or per_contact_s < 0 or overhead_s < 0:
        raise InputError(SOURCE, f"cannot estimate {contacts} contacts at {per_contact_s} s each")
    base = contacts * per_contact_s + overhead_s
    return timedelta(seconds=base * (1.0 + config.margin_fraction) + config.margin_s)


def durations(per_contact_s: float, config: SchedulerConfig) -> Durations:
    """Return the check's and the calibration's estimates at ``per_contact_s``."""
    return Durations(
        check=estimate_duration(
            config.check_contacts, per_contact_s, config.check_overhead_s, config
        ),
        calibration=estimate_duration(
            config.calibration_contacts, per_contact_s, config.calibration_overhead_s, config
        ),
    )


def expected_durations(per_contact_s: float, config: SchedulerConfig) -> Durations:
    """Return the check's and the calibration's expected robot time: no margin (the budget's)."""
    return durations(per_contact_s, replace(config, margin_fraction=0.0, margin_s=0.0))
