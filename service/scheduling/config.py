"""The policy's parameters: how much risk, how often a check, how long a run is booked for.

The first link of the scheduling chain: every other module of
:mod:`service.scheduling` may import it, it imports none of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import timedelta

from calibration.errors import InputError

SOURCE = "scheduler"  # what the policy's errors name


@dataclass(frozen=True, kw_only=True)
class SchedulerConfig:
    """The policy's parameters (SI; the durations' margin: :mod:`service.scheduling.durations`)."""

    risk: float = 0.05  # acceptable probability of exceeding the threshold
    # With a cell-time budget: the risk at which a calibration is due when the
    # bucket is empty (service.scheduling.policy.due_risk); ``risk`` when it is full.
    budget_risk: float = 0.5
    check_band: float = 0.25  # a check is worth it from check_band x risk on
    check_every: timedelta = timedelta(hours=4)  # no two unforced checks closer
    recheck_after: timedelta = timedelta(minutes=10)  # a settling check after the last check
    late_slack: timedelta = timedelta(seconds=60)  # a cold window's calibration: before its end
    margin_fraction: float = 0.2
    margin_s: float = 10.0
    stop_s: float = 30.0  # a safe stop: finish the contact under way, retract
    check_contacts: int = 6
    calibration_contacts: int = 40
    check_overhead_s: float = 20.0  # connect, tare, move to the first pose
    calibration_overhead_s: float = 60.0  # the same plus the solve and the gates

    def __post_init__(self) -> None:
        if not 0 < self.risk < 1:
            raise InputError(SOURCE, f"risk must be in (0, 1), got {self.risk!r}")
        if not 0 < self.budget_risk < 1:
            raise InputError(SOURCE, f"budget_risk must be in (0, 1), got {self.budget_risk!r}")
        if not 0 < self.check_band <= 1:
            raise InputError(SOURCE, f"check_band must be in (0, 1], got {self.check_band!r}")
        for name in ("margin_fraction", "margin_s", "stop_s"):
            if getattr(self, name) < 0:
                raise InputError(SOURCE, f"{name} must not be negative")
        for name in ("check_contacts", "calibration_contacts"):
            if getattr(self, name) < 1:
                raise InputError(SOURCE, f"{name} must be at least 1")
