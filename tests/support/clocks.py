"""The tests' clock: a wall clock that moves only when told (``clock.now = ...``)."""

from __future__ import annotations

from datetime import datetime


class FrozenClock:
    """A clock for a store or a service under test: returns ``now``, set by the test."""

    def __init__(self, now: datetime) -> None:
        if now.tzinfo is None:
            raise ValueError("the store's clock is aware UTC")
        self.now = now

    def __call__(self) -> datetime:
        return self.now
