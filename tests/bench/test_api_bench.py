"""bench/api.py's machinery works: its seeded store, its verdict, a short run of the whole bench.

The seeding runs on both backends (the store's ``database_url``); the whole
bench (seed, a real ``zerocal serve``, the clients, the printed figures) on
SQLite for two seconds with three clients and a day of hourly estimates, so
that it cannot rot. No timing is asserted: the figures are printed, and the
verdict's rule is tested on recorded latencies given here.
"""

from __future__ import annotations

import asyncio
import http.server
import threading
import time
from datetime import UTC, datetime, timedelta
from typing import ClassVar

import numpy as np
import pytest
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from bench import api as bench_api
from bench.api_seed import CHECK_EVERY, TOKEN_NAME, reuse, seed
from monitors.drift import FORMAT, DriftFilter
from service.store import history, registry, tokens
from service.store.engine import make_engine
from service.store.models import AccuracyEstimate, TokenRole

END = datetime(2026, 12, 19, 12, 0, tzinfo=UTC)


def test_the_seeded_store_holds_the_robots_year_of_real_filter_states_and_a_read_token(
    database_url: str,
):
    seeded = seed(
        database_url,
        robots=2,
        days=1,
        every=timedelta(hours=1),
        end=END,
        rng=np.random.default_rng(0),
    )
    assert seeded.robots == ("bench-0", "bench-1")
    assert seeded.rows == 2 * (1 + 24)  # the monitor's first estimate, then one an hour
    assert (seeded.start, seeded.end) == (END - timedelta(days=1), END)
    assert seeded.state_bytes > 1000 and seeded.store_bytes > 0
    engine = make_engine(database_url)
    try:
        with Session(engine) as session:
            assert session.scalar(select(func.count()).select_from(AccuracyEstimate)) == 50
            robot_id = registry.robot_row(session, "bench-1").id
            rows = history.estimates(session, robot_id, since=None, until=None)
            assert [r.t for r in rows] == [seeded.start + timedelta(hours=k) for k in range(25)]
            latest = history.latest_estimate(session, robot_id)
            assert latest is not None and latest.state_version == FORMAT
            filt = DriftFilter.from_state_dict(latest.filter_state or {})
            assert filt.time == END
            assert filt.version_id == registry.active_version(session, "bench-1").version
            checks = DriftFilter.window_size(latest.filter_state or {})
            assert checks == timedelta(days=1) // CHECK_EVERY  # one check every 4 h joined it
            window = history.learning_window(session, robot_id, checks)  # each kept once
            assert DriftFilter.from_state_dict(latest.filter_state or {}, window).window_ == window
            token = tokens.authenticate(session, seeded.token)
            assert token is not None and token.name == TOKEN_NAME
            assert token.allows(TokenRole.READ) and not token.allows(TokenRole.CONTROLLER)
    finally:
        engine.dispose()
    again = reuse(database_url, every=timedelta(hours=1))  # the store kept for a later run
    assert again is not None
    assert (again.robots, again.rows, again.start, again.end) == (
        seeded.robots,
        seeded.rows,
        seeded.start,
        seeded.end,
    )
    assert again.state_bytes == pytest.approx(seeded.state_bytes)
    assert again.token != seeded.token
    engine = make_engine(database_url)
    try:
        with Session(engine) as session:
            token = tokens.authenticate(session, again.token)
            assert token is not None and token.role == TokenRole.READ
    finally:
        engine.dispose()


def test_a_store_the_bench_did_not_seed_is_not_reused(tmp_path):
    assert reuse(f"sqlite:///{tmp_path / 'empty.db'}", every=timedelta(minutes=10)) is None


def test_a_kept_store_the_bench_cannot_open_is_a_clear_error_not_a_traceback(tmp_path):
    url = f"sqlite:///{tmp_path / 'no-such-folder' / 'api.sqlite'}"
    with pytest.raises(SystemExit, match=r"bench\.api: database sqlite:///.*no-such-folder"):
        bench_api.main(["--database-url", url, "--seed-only"])


def test_a_kept_store_short_of_the_days_asked_for_is_refused_not_reused(tmp_path):
    url = f"sqlite:///{tmp_path / 'partial.db'}"  # as an interrupted --seed-only leaves it
    seed(url, robots=1, days=1, every=timedelta(hours=1), end=END, rng=np.random.default_rng(0))
    with pytest.raises(SystemExit) as refused:
        bench_api.main(["--database-url", url, "--every-min", "60", "--days", "30", "--seed-only"])
    assert "holds 1.0 days of estimates (25 rows), not the 30 of --days" in str(refused.value)
    bench_api.main(["--database-url", url, "--every-min", "60", "--days", "1", "--seed-only"])


def _recorded(latencies_ms: list[float], errors: int) -> bench_api.Recorder:
    rec = bench_api.Recorder()
    rec.latencies[bench_api.ACCURACY] = list(latencies_ms)
    rec.errors[bench_api.ACCURACY] = ["503: the database cannot be reached"] * errors
    return rec


def test_the_target_is_met_only_under_50_ms_at_the_p99_and_without_an_error():
    fast = [10.0] * 980 + [49.0] * 20
    assert ": MET (p99 49.0 ms, 0 errors of 1,000" in bench_api.verdict(_recorded(fast, 0))
    assert ": MISSED (p99 49.0 ms, 1 errors" in bench_api.verdict(_recorded(fast, 1))
    slow = [10.0] * 980 + [60.0] * 20
    assert ": MISSED (p99 60.0 ms, 0 errors" in bench_api.verdict(_recorded(slow, 0))
    assert ": MISSED" in bench_api.verdict(bench_api.Recorder())  # nothing measured


def _table(lines: list[str]) -> dict[str, list[str]]:
    """Return the figures' rows by endpoint: requests, p50, p99, errors, req/s (as printed)."""
    rows = {}
    for line in lines:
        fields = line.split()
        if len(fields) >= 6 and fields[-1].replace(".", "").isdigit():
            rows[" ".join(fields[:-5])] = fields[-5:]
    return rows


def test_the_figures_count_every_request_and_error_per_endpoint_and_in_all():
    rec = _recorded([5.0, 7.0], 1)
    rec.latencies[bench_api.HISTORY_WEEK] = [20.0, 30.0, 40.0]
    rows = _table(bench_api.figures(rec, wall=2.0))
    assert rows[bench_api.HISTORY_WEEK] == ["3", "30.0", "39.8", "0", "1.5"]
    assert rows[bench_api.HISTORY_MONTH] == ["0", "nan", "nan", "0", "0.0"]
    assert rows[bench_api.ACCURACY] == ["2", "6.0", "7.0", "1", "1.0"]
    assert rows["all"] == ["5", "20.0", "39.6", "1", "2.5"]


@pytest.mark.parametrize("view", [bench_api.HISTORY_WEEK, bench_api.HISTORY_MONTH])
def test_a_history_view_asks_for_the_dashboards_range(view: str):
    params = bench_api.history_params(view, END)
    days = 7 if view == bench_api.HISTORY_WEEK else 30
    assert datetime.fromisoformat(params["since"]) == END - timedelta(days=days)
    assert params.get("every") == (None if view == bench_api.HISTORY_WEEK else "1h")


def test_the_whole_bench_runs_against_a_real_zerocal_serve(capsys: pytest.CaptureFixture[str]):
    bench_api.main(
        [
            *("--backend", "sqlite", "--robots", "1", "--days", "1", "--every-min", "60"),
            *("--seconds", "2", "--clients", "3"),
        ]
    )
    out = capsys.readouterr().out
    assert "sqlite: 1 robots x 1 days, an estimate every 60 min: 25 rows" in out
    rows = _table(out.splitlines())
    for endpoint in (*bench_api.ENDPOINTS, "all"):
        assert int(rows[endpoint][0].replace(",", "")) > 0, endpoint  # requests made
        assert rows[endpoint][3] == "0", endpoint  # no errors
    # The views give every row of the day (its first estimate too), one page each.
    assert "history 7 d: 25 items in 1 pages; history 30 d 1h: 25 items in 1 pages" in out
    assert "target p99 < 50 ms and no errors: " in out
    assert "the server logged" not in out
    assert "closed-loop floor: 3 clients x max(server, (server + bench) /" in out


def test_the_closed_loop_floor_is_littles_law_on_the_busier_of_the_server_and_the_machine(
    monkeypatch: pytest.MonkeyPatch,
):
    monkeypatch.setattr(bench_api.os, "cpu_count", lambda: 2)
    # The server's 10 ms on its one core dominates: 50 x 10 ms.
    assert "= 50 x 10.00 ms = 500 ms mean" in bench_api.closed_loop_floor(50, 0.010, 0.004)
    # A cheap server beside a costly bench: the two cores are the limit, 50 x (2 + 8) / 2 ms.
    assert "= 50 x 5.00 ms = 250 ms mean" in bench_api.closed_loop_floor(50, 0.002, 0.008)


class _Dashboards(http.server.BaseHTTPRequestHandler):
    """A loopback server that answers every GET with an empty page and notes when it came."""

    protocol_version = "HTTP/1.1"  # keep-alive: a client's port names it
    firsts: ClassVar[dict[str, float]] = {}  # the client's port -> its first request's arrival

    def do_GET(self) -> None:
        self.firsts.setdefault(str(self.client_address[1]), time.perf_counter())
        body = b'{"estimates": [], "buckets": [], "next_cursor": null}'
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: object) -> None:
        return  # quiet


def test_the_clients_first_requests_are_spread_over_one_pause_not_sent_in_a_burst():
    # Each httpx client takes ~65 ms to make; made inside the clients, 20 of them
    # blocked the loop ~1.3 s and the clients whose pauses ended then sent at once.
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Dashboards)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        api = f"http://127.0.0.1:{server.server_address[1]}"
        load = bench_api.Load(clients=20, seconds=2.5, think_s=2.0)
        asyncio.run(bench_api.drive(api, "token", ("r1",), load))
    finally:
        server.shutdown()
        server.server_close()
    firsts = sorted(_Dashboards.firsts.values())
    assert len(firsts) == 20
    gaps = np.diff(firsts)
    # Spread evenly: a client every 100 ms; in a burst, most gaps are ~0.
    assert np.median(gaps) > 0.05, gaps
