"""The GETs over real HTTP: status, paginated history (every row once), versions, URDF, metrics."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from datetime import datetime, timedelta

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families
from pydantic import TypeAdapter
from sqlalchemy import text

from monitors.drift import FORMAT, DriftFilter
from service.api.schemas import HistoryPage
from service.commands.robot import robot_history
from service.runs.controller_inputs import report_event
from service.runs.status import accuracy_now
from service.store import history, registry
from tests.service.api.conftest import T0, Live

N_ESTIMATES = 1_500


def _iso(minutes: float) -> str:
    return (T0 + timedelta(minutes=minutes)).isoformat().replace("+00:00", "Z")


@pytest.fixture(scope="module")
def robot(live: Live) -> str:
    """A robot with a day of one-minute estimates, every tenth minute twice (ties)."""
    name = live.add_robot("reads")
    rows = []
    for k in range(N_ESTIMATES):
        t = T0 + timedelta(minutes=k)
        rows.append((t, 1e-4 + 1e-8 * k, 1e-5, {}))
        if k % 10 == 0:
            rows.append((t, 2e-4 + 1e-8 * k, 2e-5, {}))
    with live.store.sessions.begin() as session:
        history.add_estimates(session, registry.robot_row(session, name).id, rows, FORMAT)
    return name


def _pages(client, path: str, params: dict, key: str) -> tuple[list[dict], int]:
    rows, cursor, pages = [], None, 0
    while True:
        reply = client.get(path, params=params | ({"cursor": cursor} if cursor else {}))
        assert reply.status_code == 200, reply.text
        page = reply.json()
        assert page[key], "a page is never empty while a cursor says there is more"
        rows += page[key]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            return rows, pages


def test_the_history_pages_give_every_estimate_once_ties_included(live: Live, robot: str):
    reader = live.client("read")
    since, until = T0 + timedelta(minutes=95), T0 + timedelta(minutes=1_230)
    params = {"since": _iso(95), "until": _iso(1_230), "limit": 170}  # pages end inside ties
    rows, pages = _pages(reader, f"/robots/{robot}/history", params, "estimates")
    expected = robot_history(live.store, robot, since=since, until=until).rows()
    assert [(r["t"], r["tcp_error_m"]) for r in rows] == [
        (e["t"].replace("+00:00", "Z"), e["tcp_error_m"]) for e in expected
    ]
    assert pages == -(-len(expected) // 170)


def test_the_downsampled_history_pages_give_every_bucket_once(live: Live, robot: str):
    reader = live.client("read")
    rows, pages = _pages(
        reader,
        f"/robots/{robot}/history",
        {"every": "1h", "limit": 7, "since": _iso(30)},
        "buckets",
    )
    expected = robot_history(
        live.store, robot, since=T0 + timedelta(minutes=30), every=timedelta(hours=1)
    ).rows()
    assert [(r["start"], r["n"], r["tcp_error_max_m"]) for r in rows] == [
        (b["start"].replace("+00:00", "Z"), b["n"], b["tcp_error_max_m"]) for b in expected
    ]
    assert rows[0]["n"] == 30 + 3  # 06:30-07:00 and its ties at :30, :40, :50
    assert pages == -(-len(expected) // 7)


@pytest.mark.parametrize(
    "params",
    [{"limit": 170, "since": _iso(95)}, {"every": "1h", "limit": 7}, {"every": "15min"}],
    ids=["rows", "buckets", "one page"],
)
def test_a_history_page_is_the_bytes_its_response_model_gives(live: Live, robot: str, params):
    # The route encodes its page itself (service.api.json_bytes): the bytes must
    # be those FastAPI's validation against HistoryPage would have sent.
    reply = live.client("read").get(f"/robots/{robot}/history", params=params)
    assert reply.status_code == 200 and reply.headers["content-type"] == "application/json"
    model = HistoryPage.model_validate_json(reply.content)
    assert model.estimates or model.buckets
    assert TypeAdapter(HistoryPage).dump_json(model) == reply.content


@pytest.mark.parametrize(
    ("params", "words"),
    [
        ({"since": "2026-12-15T06:00:00"}, "query.since"),
        ({"since": _iso(60), "until": _iso(60)}, "not after since"),
        ({"every": "1 fortnight"}, "30s, 15min, 1h, 1d"),
        ({"every": "0s"}, "more than 0 s"),
        ({"limit": 0}, "query.limit"),
        ({"cursor": "bm90IG91cnM"}, "not a cursor this API gave"),
    ],
)
def test_a_bad_history_query_is_refused_naming_it(live: Live, robot: str, params, words):
    reply = live.client("read").get(f"/robots/{robot}/history", params=params)
    assert reply.status_code == 422, reply.text
    assert words in reply.json()["detail"]


def test_a_cursor_belongs_to_its_query(live: Live, robot: str):
    reader = live.client("read")
    page = reader.get(f"/robots/{robot}/history", params={"limit": 10}).json()
    other = reader.get(
        f"/robots/{robot}/history",
        params={"limit": 10, "cursor": page["next_cursor"], "every": "1h"},
    )
    assert other.status_code == 422 and "another query" in other.json()["detail"]


def test_a_robot_shows_its_settings_state_and_estimate(live: Live, robot: str):
    reader = live.client("read")
    live.clock.now = T0 + timedelta(minutes=N_ESTIMATES)
    detail = reader.get(f"/robots/{robot}").json()
    assert detail["state"] == "idle" and detail["driver"] == "sim"
    assert detail["config"]["calibration"]["contacts"] == 24
    assert detail["policy"]["threshold_m"] == live.config.policy(robot).threshold_m
    assert detail["policy"]["budget_share"] == live.config.policy(robot).budget_share
    assert detail["policy"]["budget_risk"] is None  # no budget in this config: nothing raised
    assert detail["active_version"]["version"] == 0
    assert reader.get("/robots/nobody").status_code == 404
    bad = reader.get("/robots/no%20such")
    assert bad.status_code == 422 and "path.name" in bad.json()["detail"]
    names = [r["name"] for r in reader.get("/robots").json()["robots"]]
    assert robot in names


def test_the_active_version_and_its_urdf(live: Live, robot: str):
    reader = live.client("read")
    active = reader.get(f"/robots/{robot}/versions/active").json()
    assert active["offsets"] == [0.0] * 6 and len(active["hash"]) == 64
    urdf = reader.get(f"/robots/{robot}/versions/0/urdf")
    assert urdf.status_code == 200
    assert urdf.headers["content-type"].startswith("application/xml")
    assert urdf.headers["x-zerocal-version-hash"] == active["hash"]
    joints = ET.fromstring(urdf.text).findall("joint")
    assert len([j for j in joints if j.get("type") == "revolute"]) == 6
    missing = reader.get(f"/robots/{robot}/versions/3/urdf")
    assert missing.status_code == 404 and "no version 3" in missing.json()["detail"]


def test_jobs_and_suspect_jobs(live: Live, robot: str):
    controller, reader = live.client("controller"), live.client("read")
    plan = {
        "robot": robot,
        "horizon": {"start": _iso(0), "end": _iso(600)},
        "jobs": [{"id": "J9", "start": _iso(0), "end": _iso(60)}],
    }
    assert controller.put(f"/robots/{robot}/plan", json=plan).status_code == 200
    jobs = reader.get(f"/robots/{robot}/jobs").json()
    assert [j["job"] for j in jobs["jobs"]] == ["J9"] and jobs["threshold_m"] is None
    suspect = reader.get(f"/robots/{robot}/jobs", params={"suspect": "true"}).json()
    assert suspect["jobs"] == [] and suspect["threshold_m"] == live.config.policy(robot).threshold_m


def test_the_metrics_follow_the_store(live: Live):
    reader = live.client("read")
    never, robot = live.add_robot("metrics"), live.add_robot("measured")
    event = {"kind": "power_cycle"}  # a filter state now: an estimate to export
    assert live.client("controller").post(f"/robots/{robot}/events", json=event).status_code == 201
    families = {f.name: f for f in text_string_to_metric_families(reader.get("/metrics").text)}
    errors = {s.labels["robot"]: s.value for s in families["zerocal_tcp_error_meters"].samples}
    assert robot in errors and never not in errors  # never measured: no estimate
    accuracy = reader.get(f"/robots/{robot}/accuracy").json()["estimate"]
    assert errors[robot] == accuracy["tcp_error_m"]
    joints = {
        (s.labels["robot"], s.labels["joint"]): s.value
        for s in families["zerocal_offset_error_radians"].samples
    }
    offsets = accuracy["offset_error_rad"]
    assert {j for r, j in joints if r == robot} == {
        str(k + 1) for k, v in enumerate(offsets) if v is not None
    }
    assert all(joints[(robot, str(k + 1))] == v for k, v in enumerate(offsets) if v is not None)
    assert never not in {r for r, _ in joints}
    alerts = [s for s in families["zerocal_alerts"].samples if s.labels["robot"] == never]
    assert {s.labels["kind"] for s in alerts} == {
        "no_window",
        "knock",
        "overrun",
        "calibration_rejected",
    }
    assert all(s.value == 0 for s in alerts)
    runs = [s for s in families["zerocal_runs"].samples if s.labels["robot"] == never]
    assert len(runs) == 8 and all(s.value == 0 for s in runs)  # 2 kinds x 4 outcomes


def test_reads_are_served_while_a_writer_holds_its_transaction(live: Live, robot: str):
    # A writer mid-transaction (SQLite: the database's write lock, BEGIN
    # IMMEDIATE; PostgreSQL: the robot's row locked). Reads must not queue
    # behind it: each would wait out the busy timeout (30 s) and fail.
    reader = live.client("read")
    reader.timeout = httpx.Timeout(10.0)
    with live.store.engine.connect() as writer:
        writer.begin()
        writer.execute(text("UPDATE robots SET name = name WHERE name = :n"), {"n": robot})
        for path in ("/health", f"/robots/{robot}", f"/robots/{robot}/history?limit=5", "/metrics"):
            assert reader.get(path).status_code == 200, path
        writer.rollback()


def test_the_accuracy_read_sees_a_write_made_outside_the_api(live: Live):
    # The API keeps each robot's newest estimate (service.runs.status.AccuracyCache):
    # a write the scheduler or the CLI makes in the store is seen by the next read.
    reader, name = live.client("read"), live.add_robot("cached")
    live.clock.now = T0 + timedelta(hours=30)
    report_event(live.store, live.monitor, name, "power_cycle", at=None, who="scheduler")
    first = reader.get(f"/robots/{name}/accuracy").json()["estimate"]
    assert reader.get(f"/robots/{name}/accuracy").json()["estimate"] == first
    report_event(live.store, live.monitor, name, "collision", at=None, who="scheduler")
    second = reader.get(f"/robots/{name}/accuracy").json()["estimate"]
    assert second["tcp_error_std_m"] > first["tcp_error_std_m"]
    with live.store.sessions() as session:
        fresh = accuracy_now(session, live.monitor, name, live.config.policy(name), live.clock())
    assert fresh is not None and second["tcp_error_m"] == fresh.tcp_error_m
    shown = reader.get(f"/robots/{name}").json()["accuracy"]
    assert (shown["tcp_error_std_m"], shown["probability_over_threshold"]) == (
        fresh.tcp_error_std_m,
        fresh.probability_over_threshold,
    )


def test_the_accuracy_names_each_joints_offset_error_with_its_std(live: Live):
    """The stored filter's offset error, propagated to the reply's ``t``, joint by joint."""
    reader = live.client("read")
    robot = live.add_robot("joints")
    event = {"kind": "power_cycle"}
    assert live.client("controller").post(f"/robots/{robot}/events", json=event).status_code == 201
    estimate = reader.get(f"/robots/{robot}/accuracy").json()["estimate"]
    with live.store.sessions() as session:
        latest = history.latest_estimate(session, registry.robot_row(session, robot).id)
    assert latest is not None and latest.filter_state is not None
    filt = DriftFilter.from_state_dict(latest.filter_state)
    filt.advance(datetime.fromisoformat(estimate["t"]))
    mean, cov = filt.offset_error()
    assert len(estimate["offset_error_rad"]) == len(estimate["offset_error_std_rad"]) == 6
    assert any(estimate["monitored"])
    for j, monitored in enumerate(estimate["monitored"]):
        if monitored:
            assert estimate["offset_error_rad"][j] == pytest.approx(mean[j], abs=1e-15)
            std = estimate["offset_error_std_rad"][j]
            assert std == pytest.approx(math.sqrt(cov[j, j]), rel=1e-12) and std > 0
        else:
            assert estimate["offset_error_rad"][j] is None
            assert estimate["offset_error_std_rad"][j] is None
