"""The writes over real HTTP: plans checked (422 naming the job), reports move the estimate,
activate and rollback move the pointer and are audited, refusals write nothing.
"""

from __future__ import annotations

from datetime import timedelta

import pytest

from service.commands.schedule import robot_plan_document
from tests.service.api.conftest import MAX_BODY, T0, Live
from tests.support.versions import candidate


def _iso(minutes: float) -> str:
    return (T0 + timedelta(minutes=minutes)).isoformat().replace("+00:00", "Z")


def _plan(name: str, jobs: list[tuple[str, float, float]], end: float = 480) -> dict:
    return {
        "robot": name,
        "horizon": {"start": _iso(0), "end": _iso(end)},
        "jobs": [{"id": j, "start": _iso(a), "end": _iso(b)} for j, a, b in jobs],
    }


def _candidate(live: Live, name: str, offset: float) -> int:
    with live.store.sessions.begin() as session:
        return candidate(
            session, name, [offset, 0, 0, 0, 0, 0], live.clock, verdict={"ok": True, "reasons": []}
        ).version


@pytest.fixture(scope="module")
def clients(live: Live):
    return live.client("read"), live.client("controller"), live.client("operator")


def test_a_plan_is_stored_and_a_wrong_one_refused_naming_the_job(live: Live, clients):
    reader, controller, _ = clients
    name = live.add_robot("plan")
    good = _plan(name, [("J1", 0, 45), ("J2", 60, 180)])
    woken = len(live.woken)
    reply = controller.put(f"/robots/{name}/plan", json=good)
    assert reply.status_code == 200, reply.text
    assert len(live.woken) == woken + 1  # the daemon is told (zerocal serve: it decides now)
    stored = reply.json()
    assert [(w["start"], w["end"]) for w in stored["windows"]] == [
        (_iso(45), _iso(60)),
        (_iso(180), _iso(480)),
    ]
    refused = {
        "overlap": (_plan(name, [("J1", 0, 45), ("J2", 30, 90)]), ["'J1'", "'J2'", "overlap"]),
        "ends before it starts": (_plan(name, [("J3", 90, 60)]), ["'J3'", "before it starts"]),
        "outside the horizon": (_plan(name, [("J4", 400, 500)]), ["'J4'", "outside the horizon"]),
        "horizon reversed": (_plan(name, [], end=-60), ["horizon.end", "not after"]),
        "another robot": (_plan("cell9", [("J5", 0, 10)]), ["'cell9'"]),
        "id twice": (_plan(name, [("J6", 0, 10), ("J6", 20, 30)]), ["'J6'", "twice"]),
    }
    naive = _plan(name, [("J7", 0, 10)])
    naive["jobs"][0]["start"] = "2026-12-15T06:00:00"
    refused["naive time"] = (naive, ["'J7'", "zone"])
    extra = _plan(name, [("J8", 0, 10)]) | {"shift": "early"}
    refused["unknown field"] = (extra, ["unknown field", "shift"])
    long_id = _plan(name, [("J" * 201, 0, 10)])
    refused["id too long"] = (long_id, ["at most 200"])
    for what, (doc, words) in refused.items():
        reply = controller.put(f"/robots/{name}/plan", json=doc)
        assert reply.status_code == 422, (what, reply.text)
        assert all(w in reply.json()["detail"] for w in words), (what, reply.json())
    assert controller.put(f"/robots/{name}/plan", json=[1, 2]).status_code == 422
    assert len(live.woken) == woken + 1  # a refused write wakes no one
    jobs = reader.get(f"/robots/{name}/jobs").json()["jobs"]
    assert [j["job"] for j in jobs] == ["J1", "J2"]  # only the good plan's
    entries = reader.get(f"/robots/{name}/audit").json()["entries"]
    assert [(e["who"], e["action"]) for e in entries] == [
        ("controller-token", "PUT /robots/{name}/plan")
    ]
    assert controller.put("/robots/nobody/plan", json=_plan("nobody", [])).status_code == 404


def test_an_event_and_an_observation_change_the_estimate(live: Live, clients):
    reader, controller, _ = clients
    name = live.add_robot("report")
    assert reader.get(f"/robots/{name}/accuracy").json() == {"robot": name, "estimate": None}
    live.clock.now = T0 + timedelta(minutes=5)
    reply = controller.post(f"/robots/{name}/events", json={"kind": "power_cycle", "at": _iso(4)})
    assert reply.status_code == 201, reply.text
    event = reply.json()
    assert event["kind"] == "power_cycle" and event["request"] == "check"
    assert event["at"] == _iso(4)
    first = reader.get(f"/robots/{name}/accuracy").json()["estimate"]
    # The event's estimate, propagated from its time to now: a little wider.
    assert (first["estimated_at"], first["t"]) == (_iso(4), _iso(5))
    assert first["tcp_error_std_m"] >= event["estimate"]["tcp_error_std_m"]
    assert first["tcp_error_m"] == pytest.approx(event["estimate"]["tcp_error_m"], rel=1e-3)
    # An observed error far from the estimate (50 mm, measured to 0.1 mm) fails the
    # filter's test: a knock; the offsets widen and a calibration is requested.
    reply = controller.post(
        f"/robots/{name}/observations", json={"error_m": 0.05, "std_m": 1e-4, "at": _iso(5)}
    )
    assert reply.status_code == 201, reply.text
    observed = reply.json()
    assert observed["estimate"]["knock_suspected"] and observed["request"] == "calibration"
    second = reader.get(f"/robots/{name}/accuracy").json()["estimate"]
    assert second["tcp_error_std_m"] > 2 * first["tcp_error_std_m"]
    assert second["tcp_error_m"] > 2 * first["tcp_error_m"]
    status = reader.get(f"/robots/{name}").json()
    assert status["state"] == "alert" and [a["kind"] for a in status["alerts"]] == ["knock"]
    runs = reader.get(f"/robots/{name}/runs").json()["runs"]
    assert [(r["kind"], r["requester"], r["state"]) for r in runs] == [
        ("calibration", "controller-token", "planned"),
        ("check", "controller-token", "planned"),
    ]
    entries = reader.get(f"/robots/{name}/audit").json()["entries"]
    assert [e["action"] for e in entries] == [
        "POST /robots/{name}/observations",
        "POST /robots/{name}/events",
    ]
    assert entries[0]["detail"]["error_m"] == 0.05 and entries[1]["detail"]["kind"] == "power_cycle"


@pytest.mark.parametrize(
    ("path", "body", "words"),
    [
        ("events", {"kind": "earthquake"}, ["earthquake", "collision"]),
        ("events", {"kind": "collision", "at": "2026-12-15T06:00:00"}, ["body.at", "timezone"]),
        ("events", {"kind": "collision", "at": "2027-01-01T00:00:00Z"}, ["future"]),
        ("events", {"kind": "collision", "who": "me"}, ["body.who", "Extra"]),
        ("observations", {"error_m": -1e-3, "std_m": 1e-5}, ["body.error_m"]),
        ("observations", {"error_m": 1e-3, "std_m": 0}, ["body.std_m"]),
        ("observations", {"error_m": 1e-3}, ["body.std_m", "required"]),
    ],
)
def test_a_bad_report_is_refused_naming_the_field(live: Live, clients, path, body, words):
    reader, controller, _ = clients
    name = live.add_robot("bad-report")
    reply = controller.post(f"/robots/{name}/{path}", json=body)
    assert reply.status_code == 422, reply.text
    assert all(w in reply.json()["detail"] for w in words), reply.json()
    assert reader.get(f"/robots/{name}/accuracy").json()["estimate"] is None
    assert reader.get(f"/robots/{name}/audit").json()["entries"] == []


def test_activate_and_rollback_move_the_active_version_and_are_audited(live: Live, clients):
    reader, _, operator = clients
    name = live.add_robot("versions")
    one, two = _candidate(live, name, 0.001), _candidate(live, name, 0.002)

    def active() -> int:
        return reader.get(f"/robots/{name}/versions/active").json()["version"]

    reply = operator.post(f"/robots/{name}/versions/{one}/activate", json={"reason": "inspected"})
    assert reply.status_code == 200, reply.text
    assert reply.json()["version"] == one and reply.json()["offsets"][0] == 0.001
    assert active() == one
    assert operator.post(
        f"/robots/{name}/versions/{two}/activate", json={"reason": "newer"}
    ).json()["active"]
    assert active() == two
    assert (
        operator.post(f"/robots/{name}/rollback", json={"reason": "worse"}).json()["version"] == one
    )
    assert active() == one
    assert (
        operator.post(f"/robots/{name}/rollback", json={"reason": "again"}).json()["version"] == 0
    )
    refused = [
        (f"/robots/{name}/rollback", {"reason": "once more"}, 409, "no earlier active version"),
        (f"/robots/{name}/versions/0/activate", {"reason": "x"}, 409, "already the active one"),
        (f"/robots/{name}/versions/9/activate", {"reason": "x"}, 404, "no version 9"),
        (f"/robots/{name}/versions/1/activate", {"reason": ""}, 422, "body.reason"),
        (f"/robots/{name}/versions/1/activate", {"reason": "   "}, 422, "reason must not be empty"),
        (f"/robots/{name}/versions/1/activate", {}, 422, "body.reason"),
        ("/robots/nobody/versions/1/activate", {"reason": "x"}, 404, "'nobody'"),
    ]
    for path, body, status, words in refused:
        reply = operator.post(path, json=body)
        assert reply.status_code == status, (path, reply.text)
        assert words in reply.json()["detail"], reply.json()
    assert active() == 0
    versions = reader.get(f"/robots/{name}/versions").json()
    moves = [
        (e["kind"], e["version"], e["who"], e["reason"])
        for v in versions
        for e in v["events"]
        if e["kind"] in ("activate", "rollback") and e["who"] != "test"
    ]
    assert sorted(moves, key=lambda m: m[3]) == sorted(
        [
            ("activate", one, "operator-token", "inspected"),
            ("activate", two, "operator-token", "newer"),
            ("rollback", one, "operator-token", "worse"),
            ("rollback", 0, "operator-token", "again"),
        ],
        key=lambda m: m[3],
    )
    entries = reader.get(f"/robots/{name}/audit").json()["entries"]
    assert [(e["who"], e["action"], e["detail"]["version"]) for e in entries] == [
        ("operator-token", "POST /robots/{name}/rollback", 0),
        ("operator-token", "POST /robots/{name}/rollback", one),
        ("operator-token", "POST /robots/{name}/versions/{version}/activate", two),
        ("operator-token", "POST /robots/{name}/versions/{version}/activate", one),
    ]


def test_a_second_forced_calibration_is_a_conflict_and_no_plan_no_window(live: Live, clients):
    _, _, operator = clients
    name = live.add_robot("force")
    reply = operator.post(f"/robots/{name}/calibrations", json={"reason": "after a crash"})
    assert reply.status_code == 202, reply.text
    accepted = reply.json()
    assert accepted["window"] is None and "no idle window" in accepted["note"]
    again = operator.post(f"/robots/{name}/calibrations", json={"reason": "twice"})
    assert again.status_code == 409
    assert f"already planned: run {accepted['run']['run']}" in again.json()["detail"]
    assert operator.post(f"/robots/{name}/calibrations", json={}).status_code == 422


def test_bodies_over_the_limit_or_not_json_are_refused(live: Live, clients):
    reader, controller, _ = clients
    name = live.add_robot("body")
    path = f"/robots/{name}/events"
    json_type = {"content-type": "application/json"}
    declared = controller.post(path, content=b" " * (MAX_BODY + 1), headers=json_type)
    assert declared.status_code == 413 and f"{MAX_BODY} bytes" in declared.json()["detail"]

    def chunks():  # no Content-Length: sent chunked, refused as the bytes pass the limit
        for _ in range(4):
            yield b" " * (MAX_BODY // 3)

    streamed = controller.post(path, content=chunks(), headers=json_type)
    assert streamed.status_code == 413
    broken = controller.post(path, content=b'{"kind": "collision"', headers=json_type)
    assert broken.status_code == 400 and "not JSON" in broken.json()["detail"]
    assert reader.get(f"/robots/{name}/audit").json()["entries"] == []
    assert reader.get(f"/robots/{name}/accuracy").json()["estimate"] is None


def test_a_write_whose_audit_entry_fails_is_not_stored(live: Live):
    # A fake audit hook that fails: the store cannot be made to refuse the
    # audit row on demand; the plan, written in the same transaction, must go.
    name = live.add_robot("atomic")

    def failing(_session, _stored):
        raise RuntimeError("audit log unavailable")

    with pytest.raises(RuntimeError, match="audit log unavailable"):
        robot_plan_document(
            live.store, name, _plan(name, [("J1", 0, 10)]), source="plan", audit=failing
        )
    reader = live.client("read")
    assert reader.get(f"/robots/{name}/jobs").json()["jobs"] == []


@pytest.mark.parametrize(
    ("path", "raw", "words"),
    [
        ("calibrations", rb'{"reason": "tool \u0000 changed"}', "NUL"),
        ("calibrations", rb'{"reason": "tool \ud800 changed"}', "unicode string"),
        ("calibrations", rb'{"reason": "x", "\ud800": 1}', "unicode string"),
        (
            "plan",
            rb'{"robot": "R", "horizon": {"start": "2026-12-15T06:00:00Z", '
            rb'"end": "2026-12-15T07:00:00Z"}, "jobs": [{"id": "J\ud800", '
            rb'"start": "2026-12-15T06:00:00Z", "end": "2026-12-15T06:10:00Z"}]}',
            "printable",
        ),
        ("events", rb'{"kind": "collision", "at": "2026-12-14T06:00:00Z"}', "before robot"),
        (
            "plan",
            rb'{"robot": "R", "horizon": {"start": "9999-12-31T23:59:59-01:00", '
            rb'"end": "9999-12-31T23:59:59Z"}, "jobs": []}',
            "between 1970 and 9000",
        ),
    ],
)
def test_what_a_column_cannot_hold_is_refused(live: Live, clients, path, raw, words):
    reader, controller, operator = clients
    name = live.add_robot("hostile")
    client = operator if path == "calibrations" else controller
    send = client.put if path == "plan" else client.post
    reply = send(
        f"/robots/{name}/{path}",
        content=raw.replace(b'"R"', f'"{name}"'.encode()),
        headers={"content-type": "application/json"},
    )
    assert reply.status_code == 422, reply.text
    assert words in reply.json()["detail"]
    assert reader.get(f"/robots/{name}/audit").json()["entries"] == []
    assert reader.get(f"/robots/{name}/runs").json()["runs"] == []
