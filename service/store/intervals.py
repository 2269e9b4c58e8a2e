"""The interval of a downsampled history: ``30s``, ``15min``, ``1h``, ``1d``, parsed and checked.

Plain Python, so that ``zerocal robot history --every`` checks its option as
it parses it, without loading SQLAlchemy; :mod:`service.store.downsample`
aggregates the history by it.
"""

from __future__ import annotations

import re
from datetime import timedelta

from service.store.errors import HistoryError

MAX_EVERY = timedelta(days=366)  # one bucket a year at the coarsest
_UNITS = {"s": 1, "m": 60, "min": 60, "h": 3600, "d": 86400}
_EVERY = re.compile(r"\s*(\d+)\s*(s|min|m|h|d)\s*")


def parse_every(text: str) -> timedelta:
    """Return the interval that ``text`` names: ``30s``, ``15min`` (or ``15m``), ``1h``, ``1d``.

    One whole number and one unit; more than zero and at most :data:`MAX_EVERY`.
    Raises :class:`HistoryError` naming the value otherwise.
    """
    match = _EVERY.fullmatch(text) if isinstance(text, str) else None
    if match is None:
        raise HistoryError(
            f"interval {text!r}", "expected a whole number and a unit: 30s, 15min, 1h, 1d"
        )
    every = timedelta(seconds=int(match[1]) * _UNITS[match[2]])
    return checked_every(every, f"interval {text!r}")


def checked_every(every: timedelta, source: str) -> timedelta:
    """Return ``every`` if it is whole seconds, more than 0 and at most :data:`MAX_EVERY`.

    Raises :class:`HistoryError` naming ``source`` otherwise.
    """
    if not isinstance(every, timedelta):
        raise HistoryError(source, f"expected a timedelta, got {type(every).__name__}")
    if every <= timedelta(0) or every > MAX_EVERY:
        raise HistoryError(source, f"must be more than 0 s and at most {MAX_EVERY.days} days")
    if every.microseconds:
        raise HistoryError(source, "must be a whole number of seconds")
    return every
