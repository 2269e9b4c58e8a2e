"""What the scheduler's tests share: the shift's start, the default policy, its durations.

``at(minutes)`` is the aware time that many minutes after :data:`T0`.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from service.scheduling.config import SchedulerConfig
from service.scheduling.durations import DEFAULT_SECONDS_PER_CONTACT, durations

T0 = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)
CONFIG = SchedulerConfig()
DUR = durations(DEFAULT_SECONDS_PER_CONTACT, CONFIG)  # check ~1.5 min, calibration ~5 min


def at(minutes: float) -> datetime:
    """Return the aware time ``minutes`` after :data:`T0`."""
    return T0 + timedelta(minutes=minutes)
