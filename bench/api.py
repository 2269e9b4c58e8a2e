"""The HTTP API under dashboard load: 50 clients on one ``zerocal serve`` (printed, not asserted).

    .venv/bin/python -m bench.api [--seconds 60] [--clients 50] [--backend sqlite|postgresql|both]
        [--robots 3] [--days 365] [--every-min 10] [--think-s 0] [--postgres URL]
        [--database-url URL [--seed-only]]

Per backend: a store (a SQLite file in a temporary folder, or a fresh
PostgreSQL database on ``--postgres``, dropped afterwards) seeded with a year
of real estimates (bench/api_seed.py says how dense and why), a read token.
Seeding a year takes tens of minutes, so ``--database-url`` names a store to
keep instead: seeded on the first run (``--seed-only`` stops there), reused
as it is on the next ones (its year then ends when it was seeded);
then ONE real ``zerocal serve`` process (``[api] port = 0``, OPC UA off, a
one-hour tick, so the scheduler's first tick is its only one) on it, its URL
read from its ``listening`` log line. The load starts after the first tick
has logged a decision for every robot (the tick shares the process) and one
warm-up round of every query on every robot (the working-volume metric is
computed once per process and cached).

``--clients`` closed-loop clients (asyncio, one ``httpx.AsyncClient`` each:
its own keep-alive connection, as separate dashboards), for ``--seconds``,
each on robot ``index % robots``, moving to the next robot after every
round, alternating a history query and ``GET /robots/{name}/accuracy``. The
history query alternates between the two views of a dashboard: the last 7
days as they are (``since=``, every page followed by its cursor), and the
last 30 days downsampled ``every=1h`` (720 buckets, paged the same way).
Every request's latency (from sending to the whole body read) and every
error (a non-2xx status, a transport exception, a page whose body is not
the expected JSON) is recorded; each page is one request. ``--think-s``
makes each client wait that long between requests, the clients' starts
spread evenly over one pause (dashboards that poll are not in step); 0, the
default, is back to back: the issue's load. The verdict is for what was run.

Printed per backend: the store (rows, mean filter-state size, size on disk,
seeding time); the server's CPU over the load (user + system, from /proc, in
cores and per request) beside the bench's own (the clients share the
machine); per endpoint the requests, p50 and p99 [ms], errors and
requests/s; the answers' sizes (rows and buckets per view, to see the
queries are the dashboard's); then the target: p99 under 50 ms over all
requests and no errors, MET or MISSED with the figures. The machine's load
average is printed: these are wall times on a shared machine.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import statistics
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy.engine import make_url

from bench.api_seed import Seeded, now_utc, reuse, seed
from bench.api_serve import Served, cpu_seconds, serving
from bench.store import each_backend
from service.store.errors import StoreError

TARGET_P99_MS = 50.0
TIMEOUT_S = 30.0
HISTORY_WEEK = "history 7 d"
HISTORY_MONTH = "history 30 d 1h"
ACCURACY = "accuracy"
ENDPOINTS = (HISTORY_WEEK, HISTORY_MONTH, ACCURACY)


@dataclass
class Recorder:
    """Every request's latency [ms] and every error, by endpoint; the answers' sizes."""

    latencies: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    errors: dict[str, list[str]] = field(default_factory=lambda: defaultdict(list))
    items: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))
    pages: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))


@dataclass(frozen=True, kw_only=True)
class Load:
    """What the clients do: how many, how long, the pause between requests."""

    clients: int
    seconds: float
    think_s: float = 0.0


def history_params(view: str, now: datetime) -> dict[str, str]:
    """Return the query of a history view at ``now``: since (and every) as the dashboard asks."""
    if view == HISTORY_WEEK:
        return {"since": (now - timedelta(days=7)).isoformat()}
    return {"since": (now - timedelta(days=30)).isoformat(), "every": "1h"}


async def timed_get(
    http: httpx.AsyncClient, endpoint: str, path: str, params: dict[str, str], rec: Recorder
) -> dict[str, object] | None:
    """GET ``path``; record its latency, and an error unless it is 2xx JSON. Return the body."""
    start = time.perf_counter()
    try:
        response = await http.get(path, params=params)
        body = response.json() if response.is_success else None
    except (httpx.HTTPError, ValueError) as exc:
        rec.latencies[endpoint].append(1e3 * (time.perf_counter() - start))
        rec.errors[endpoint].append(f"{type(exc).__name__}: {exc}")
        return None
    rec.latencies[endpoint].append(1e3 * (time.perf_counter() - start))
    if not response.is_success:
        rec.errors[endpoint].append(f"{response.status_code}: {response.text[:200]}")
        return None
    if not isinstance(body, dict):
        rec.errors[endpoint].append(f"{response.status_code}: not a JSON object")
        return None
    return body


async def read_history(http: httpx.AsyncClient, robot: str, view: str, rec: Recorder) -> None:
    """Read one history view of ``robot`` to its last page (each page is one request)."""
    first = history_params(view, now_utc())
    params = first
    items = pages = 0
    while True:
        body = await timed_get(http, view, f"robots/{robot}/history", params, rec)
        if body is None:
            return
        rows, buckets = body.get("estimates"), body.get("buckets")
        if not isinstance(rows, list) or not isinstance(buckets, list):
            rec.errors[view].append("200: a history page without its estimates and buckets")
            return
        items, pages = items + len(rows) + len(buckets), pages + 1
        cursor = body.get("next_cursor")
        if cursor is None:
            break
        params = {**first, "cursor": str(cursor)}  # a cursor belongs to its first page's query
    rec.items[view].append(items)
    rec.pages[view].append(pages)


async def client(
    index: int,
    http: httpx.AsyncClient,
    robots: tuple[str, ...],
    load: Load,
    stop_at: float,
    rec: Recorder,
) -> None:
    """One dashboard: history and accuracy in turn on its robots until ``stop_at``."""
    # Dashboards that poll are not in step: client k starts k/n of a pause late.
    await asyncio.sleep(load.think_s * index / load.clients)
    turn = index
    while time.perf_counter() < stop_at:
        robot = robots[turn % len(robots)]
        view = (HISTORY_WEEK, HISTORY_MONTH)[(turn // len(robots)) % 2]
        await read_history(http, robot, view, rec)
        await asyncio.sleep(load.think_s)
        if time.perf_counter() >= stop_at:
            break
        await timed_get(http, ACCURACY, f"robots/{robot}/accuracy", {}, rec)
        await asyncio.sleep(load.think_s)
        turn += 1


async def warm_up(api: str, token: str, robots: tuple[str, ...]) -> Recorder:
    """Make every query once on every robot (not counted); return what it recorded."""
    rec = Recorder()
    headers = {"Authorization": f"Bearer {token}"}
    async with httpx.AsyncClient(base_url=api + "/", headers=headers, timeout=TIMEOUT_S) as http:
        for robot in robots:
            for view in (HISTORY_WEEK, HISTORY_MONTH):
                await read_history(http, robot, view, rec)
            await timed_get(http, ACCURACY, f"robots/{robot}/accuracy", {}, rec)
    return rec


async def drive(
    api: str, token: str, robots: tuple[str, ...], load: Load
) -> tuple[Recorder, float]:
    """Run ``load.clients`` clients for ``load.seconds``; return the record and wall time [s].

    Every client's ``httpx.AsyncClient`` is made before the clock starts:
    making one takes about 65 ms of CPU (its TLS context, even for http), and
    made inside the clients they blocked the loop for about 3 s at the
    start, so the clients whose pauses ended then sent together and stayed
    in step for the whole run (the think-time tail the bench measured until
    then).
    """
    rec = Recorder()
    headers = {"Authorization": f"Bearer {token}"}
    https = [
        httpx.AsyncClient(base_url=api + "/", headers=headers, timeout=TIMEOUT_S)
        for _ in range(load.clients)
    ]
    try:
        start = time.perf_counter()
        stop_at = start + load.seconds
        await asyncio.gather(
            *(client(k, http, robots, load, stop_at, rec) for k, http in enumerate(https))
        )
        return rec, time.perf_counter() - start
    finally:
        await asyncio.gather(*(http.aclose() for http in https))


def measure(served: Served, seeded: Seeded, load: Load) -> tuple[Recorder, float, float, float]:
    """Warm up, then drive the load; return the record, wall [s], server and bench CPU [s]."""
    warm = asyncio.run(warm_up(served.api, seeded.token, seeded.robots))
    problems = [e for errors in warm.errors.values() for e in errors]
    if problems:
        raise RuntimeError(f"the warm-up failed ({len(problems)} errors), first: {problems[0]}")
    server_before, bench_before = cpu_seconds(served.pid), time.process_time()
    rec, wall = asyncio.run(drive(served.api, seeded.token, seeded.robots, load))
    server_cpu = cpu_seconds(served.pid) - server_before
    return rec, wall, server_cpu, time.process_time() - bench_before


def percentile(values: list[float], q: float) -> float:
    """Return the ``q`` percentile of ``values`` (NaN when there are none)."""
    return float(np.percentile(values, q)) if values else float("nan")


def figures(rec: Recorder, wall: float) -> list[str]:
    """Return the table of requests, p50, p99, errors and requests/s per endpoint and in all."""
    lines = [
        f"  {'endpoint':18s} {'requests':>9s} {'p50 ms':>8s} {'p99 ms':>8s} {'errors':>7s} "
        f"{'req/s':>7s}"
    ]
    everything: list[float] = []
    errors = 0
    for endpoint in (*ENDPOINTS, "all"):
        if endpoint == "all":
            times, n_errors = everything, errors
        else:
            times, n_errors = rec.latencies[endpoint], len(rec.errors[endpoint])
            everything, errors = everything + times, errors + n_errors
        lines.append(
            f"  {endpoint:18s} {len(times):9,d} {percentile(times, 50):8.1f} "
            f"{percentile(times, 99):8.1f} {n_errors:7,d} {len(times) / wall:7.1f}"
        )
    return lines


def answers(rec: Recorder) -> str:
    """Return a line with the views' sizes: items and pages per read (median)."""
    parts = []
    for view in (HISTORY_WEEK, HISTORY_MONTH):
        items, pages = rec.items[view], rec.pages[view]
        if items:
            parts.append(
                f"{view}: {statistics.median(items):.0f} items in "
                f"{statistics.median(pages):.0f} pages"
            )
        else:
            parts.append(f"{view}: no complete read")
    return "  answers (median per read): " + "; ".join(parts)


def verdict(rec: Recorder) -> str:
    """Return the target line: p99 under 50 ms over all requests and no errors."""
    everything = [t for endpoint in ENDPOINTS for t in rec.latencies[endpoint]]
    errors = sum(len(rec.errors[endpoint]) for endpoint in ENDPOINTS)
    p99 = percentile(everything, 99)
    met = p99 < TARGET_P99_MS and errors == 0 and bool(everything)
    return (
        f"  target p99 < {TARGET_P99_MS:.0f} ms and no errors: {'MET' if met else 'MISSED'} "
        f"(p99 {p99:.1f} ms, {errors:,} errors of {len(everything):,} requests)"
    )


def store_line(backend: str, seeded: Seeded) -> str:
    """Return the line that says what the store holds and how long seeding it took."""
    days = (seeded.end - seeded.start).total_seconds() / 86400
    took = "seeded earlier" if math.isnan(seeded.seconds) else f"seeded in {seeded.seconds:.0f} s"
    return (
        f"{backend}: {len(seeded.robots)} robots x {days:.0f} days, an estimate every "
        f"{seeded.every.total_seconds() / 60:.0f} min: {seeded.rows:,} rows, filter state "
        f"{seeded.state_bytes / 1e3:.1f} kB a row, store {seeded.store_bytes / 1e9:.2f} GB, {took}"
    )


def report(
    backend: str, seeded: Seeded, load: Load, outcome: tuple[Recorder, float, float, float]
) -> None:
    """Print one backend's figures."""
    rec, wall, server_cpu, bench_cpu = outcome
    loadavg = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print("\n" + store_line(backend, seeded))
    requests = max(sum(len(rec.latencies[endpoint]) for endpoint in ENDPOINTS), 1)
    print(
        f"  {load.clients} clients for {wall:.1f} s (think {load.think_s:g} s): server CPU "
        f"{server_cpu / wall:.2f} cores ({1e3 * server_cpu / requests:.1f} ms a "
        f"request), bench CPU {bench_cpu / wall:.2f} cores ({1e3 * bench_cpu / requests:.1f} ms "
        f"a request; load average {loadavg}, {os.cpu_count()} CPUs)"
    )
    if load.think_s == 0:
        print(closed_loop_floor(load.clients, server_cpu / requests, bench_cpu / requests))
    print("\n".join(figures(rec, wall)))
    print(answers(rec))
    for endpoint in ENDPOINTS:
        if rec.errors[endpoint]:
            print(f"  first error of {endpoint}: {rec.errors[endpoint][0]}")
    print(verdict(rec))


def closed_loop_floor(clients: int, server_s: float, bench_s: float) -> str:
    """Return the least mean latency that back-to-back clients can see at these CPU costs.

    Little's law: ``clients`` always in flight at a throughput X wait
    ``clients / X`` on average. The server is one Python process (its
    request work holds the GIL, one core at most: X <= 1 / server CPU a
    request) and shares the machine's cores with the bench (X <= cores /
    (server + bench CPU a request)). The p99 is above the mean.
    """
    cores = os.cpu_count() or 1
    per_request = max(server_s, (server_s + bench_s) / cores)
    return (
        f"  closed-loop floor: {clients} clients x max(server, (server + bench) / {cores} CPUs) "
        f"= {clients} x {1e3 * per_request:.2f} ms = {1e3 * clients * per_request:.0f} ms mean "
        "latency at least (Little's law; the p99 is above it)"
    )


def run(backend: str, url: str, args: argparse.Namespace) -> None:
    """Seed one backend's store (or reuse the bench's earlier one), serve it, load it; print."""
    every = timedelta(minutes=args.every_min)
    seeded = reuse(url, every=every) if args.database_url else None
    if seeded is not None and seeded.end - seeded.start < timedelta(days=args.days) - every:
        raise SystemExit(  # an interrupted --seed-only: its year would be a few days
            f"{backend}: the kept store holds {(seeded.end - seeded.start) / timedelta(days=1):.1f}"
            f" days of estimates ({seeded.rows:,} rows), not the {args.days:g} of --days "
            "(an interrupted seeding?): drop it and seed again"
        )
    if seeded is None:
        print(f"\n{backend}: seeding ...", flush=True)
        seeded = seed(
            url,
            robots=args.robots,
            days=args.days,
            every=every,
            end=now_utc(),
            rng=np.random.default_rng(7),
            progress=lambda line: print(line, flush=True),
        )
    if args.seed_only:
        print(store_line(backend, seeded))
        return
    load = Load(clients=args.clients, seconds=args.seconds, think_s=args.think_s)
    with tempfile.TemporaryDirectory(prefix="zerocal-bench-api-") as folder:
        with serving(url, Path(folder), seeded.robots) as served:
            outcome = measure(served, seeded, load)
            server_errors = served.error_lines()
    report(backend, seeded, load, outcome)
    if server_errors:
        print(f"  the server logged {len(server_errors)} errors, first: {server_errors[0]}")


def parser() -> argparse.ArgumentParser:
    """Return the bench's argument parser."""
    parse = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parse.add_argument("--seconds", type=float, default=60.0)
    parse.add_argument("--clients", type=int, default=50)
    parse.add_argument("--backend", choices=["sqlite", "postgresql", "both"], default="both")
    parse.add_argument("--robots", type=int, default=3)
    parse.add_argument("--days", type=float, default=365.0)
    parse.add_argument("--every-min", type=float, default=10.0, help="minutes between estimates")
    parse.add_argument("--think-s", type=float, default=0.0, help="pause between requests [s]")
    parse.add_argument(
        "--database-url",
        help="bench this store instead of a new one: seeded first if the bench has not yet, "
        "reused as it is if it has (a SQLite file or a PostgreSQL database you made)",
    )
    parse.add_argument(
        "--seed-only", action="store_true", help="seed (or describe) the store and stop"
    )
    parse.add_argument(
        "--postgres",
        default="postgresql+psycopg://postgres@127.0.0.1:5432/postgres",
        help="an admin URL on the server where the bench database is made",
    )
    return parse


def main(argv: list[str] | None = None) -> None:
    """Run the bench on the backends asked for."""
    args = parser().parse_args(argv)
    if args.database_url:
        try:
            run(make_url(args.database_url).get_backend_name(), args.database_url, args)
        except StoreError as exc:  # a store the bench cannot open: say which and why
            raise SystemExit(f"bench.api: {exc}") from exc
        return
    for backend, url in each_backend(args.backend, args.postgres):
        run(backend, url, args)


if __name__ == "__main__":
    main()
