"""Time in the service: the injected clock, the wall clock, and times written as text.

Every time is timezone-aware UTC. Logic never reads the wall clock itself: it
takes a :data:`Clock` (``utc_now`` in production, an accelerated or fixed clock
in the demo and the tests).
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime
from typing import overload

Clock = Callable[[], datetime]


def utc_now() -> datetime:
    """Return the wall clock, aware UTC (the production :data:`Clock`)."""
    return datetime.now(UTC)


def iso(moment: datetime) -> str:
    """Return ``moment`` as ISO 8601 UTC with a ``Z`` (in words, reasons and logs)."""
    return moment.astimezone(UTC).isoformat().replace("+00:00", "Z")


@overload
def iso_json(moment: datetime) -> str: ...
@overload
def iso_json(moment: None) -> None: ...
@overload
def iso_json(moment: datetime | None) -> str | None: ...
def iso_json(moment: datetime | None) -> str | None:
    """Return ``moment`` as the records' JSON carries it (ISO 8601, ``+00:00``); None stays None."""
    return None if moment is None else moment.astimezone(UTC).isoformat()
