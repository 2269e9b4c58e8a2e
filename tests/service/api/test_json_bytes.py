"""The directly encoded replies: the same bytes as pydantic's for the same content."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta, timezone

import pytest
from pydantic import TypeAdapter

from service.api.json_bytes import encoded
from service.api.schemas import HistoryPage

T = datetime(2026, 12, 15, 6, 0, tzinfo=UTC)
FLOATS = [0.0, -0.0, 1.0, 0.1, 1e-5, 2.7516613006752264e-05, 1e22, 5e-324, 1.7976931348623157e308]


def _page(values: list[float], times: list[datetime]) -> dict[str, object]:
    return {
        "robot": "cell-1",
        "since": times[0],
        "until": None,
        "every_s": 3600.0,
        "estimates": [
            {"t": t, "tcp_error_m": v, "tcp_error_std_m": v / 3}
            for t, v in zip(times, values, strict=True)
        ],
        "buckets": [
            {
                "start": t,
                "end": t + timedelta(hours=1),
                "n": k + 1,
                "tcp_error_mean_m": v,
                "tcp_error_max_m": 2 * v,
                "tcp_error_std_m": v,
                "last_t": t + timedelta(minutes=59),
            }
            for k, (t, v) in enumerate(zip(times, values, strict=True))
        ],
        "next_cursor": "eyJ0Ijo",
    }


@pytest.mark.parametrize(
    "times",
    [
        [T + timedelta(minutes=k) for k in range(len(FLOATS))],
        [T + timedelta(microseconds=k) for k in range(len(FLOATS))],  # microseconds shown
    ],
    ids=["whole seconds", "microseconds"],
)
def test_a_page_encodes_as_pydantic_writes_it(times: list[datetime]):
    doc = _page(FLOATS, times)
    assert encoded(doc) == TypeAdapter(HistoryPage).dump_json(HistoryPage.model_validate(doc))


def test_nan_and_infinity_are_null_as_in_pydantic():
    doc = _page([math.nan, math.inf, -math.inf], [T, T, T])
    assert encoded(doc) == TypeAdapter(HistoryPage).dump_json(HistoryPage.model_validate(doc))
    assert b"NaN" not in encoded(doc) and b"Infinity" not in encoded(doc)


def test_a_time_in_another_zone_keeps_its_offset_as_in_pydantic():
    # The routes hand over UTC times (the store's, and UtcTime's); another zone is not rewritten.
    doc = _page([1.0], [T.astimezone(timezone(timedelta(hours=2)))])
    assert encoded(doc) == TypeAdapter(HistoryPage).dump_json(HistoryPage.model_validate(doc))
