"""A calibration forced over HTTP is booked and then run by the scheduler on the emulated cell.

The operator posts it; the reply (202) names the planned run and the window
the scheduler's rule gives it in the stored plan; one ``Daemon.tick`` books
it there and runs it on the emulated arm (a real MuJoCo cell, the real
solver and gates); the run, its contacts, the new version and the metrics
are then read back over HTTP. One calibration per backend: the slow part.
"""

from __future__ import annotations

from datetime import timedelta

from prometheus_client.parser import text_string_to_metric_families

from service.daemon.loop import Daemon
from tests.service.api.conftest import T0, Live


def _iso(minutes: float) -> str:
    return (T0 + timedelta(minutes=minutes)).isoformat().replace("+00:00", "Z")


def _plan(name: str) -> dict:
    """A shift: J1 06:00-06:30, idle 06:30-08:00, J2 08:00-09:00, idle to 10:00."""
    return {
        "robot": name,
        "horizon": {"start": _iso(0), "end": _iso(240)},
        "jobs": [
            {"id": "J1", "start": _iso(0), "end": _iso(30)},
            {"id": "J2", "start": _iso(120), "end": _iso(180)},
        ],
    }


def _metric(text: str, name: str, **labels: str) -> float:
    for family in text_string_to_metric_families(text):
        for sample in family.samples:
            if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items()):
                return float(sample.value)
    raise AssertionError(f"no sample {name} {labels}")


def test_a_forced_calibration_is_booked_and_run_by_the_scheduler(live: Live):
    live.clock.now = T0 + timedelta(minutes=10)  # inside J1: nothing may run now
    name = live.add_robot("forced")
    controller, operator = live.client("controller"), live.client("operator")
    assert controller.put(f"/robots/{name}/plan", json=_plan(name)).status_code == 200

    reply = operator.post(f"/robots/{name}/calibrations", json={"reason": "tool changed"})
    assert reply.status_code == 202, reply.text
    accepted = reply.json()
    run_id = accepted["run"]["run"]
    assert (
        accepted["run"]["state"] == "planned" and accepted["run"]["requester"] == "operator-token"
    )
    assert accepted["booked"] is False
    # The first idle window that holds it: after J1, warm from production.
    assert accepted["window"]["start"] == _iso(30) and accepted["window"]["after_job"] == "J1"
    assert accepted["start"] == _iso(30)

    daemon = Daemon(live.store, live.config, clock=live.clock)
    (decision,) = [d for d in daemon.tick() if d.run_id == run_id]  # books it, runs nothing yet
    assert decision.window is not None and decision.window.start == T0 + timedelta(minutes=30)
    status = operator.get(f"/robots/{name}").json()
    assert status["booking"]["kind"] == "calibration"
    assert status["booking"]["start"] == _iso(30)
    assert operator.get(f"/robots/{name}/runs").json()["runs"][0]["state"] == "planned"

    live.clock.now = T0 + timedelta(minutes=31)  # the window has come
    daemon.tick()
    runs = operator.get(f"/robots/{name}/runs").json()["runs"]
    request = next(r for r in runs if r["run"] == run_id)
    served = next(r for r in runs if r["run"] != run_id)
    assert request["state"] == "succeeded"
    assert request["state_reason"] == f"served by run {served['run']}"
    assert served["kind"] == "calibration" and served["requested_by"] == "scheduler"
    assert served["state"] in ("succeeded", "rejected") and served["contacts"] >= 20

    detail = operator.get(f"/robots/{name}/runs/{served['run']}").json()
    assert len(detail["contacts"]) == served["contacts"]
    assert [c["index"] for c in detail["contacts"]] == sorted(
        c["index"] for c in detail["contacts"]
    )
    assert all(len(c["q_rad"]) == 6 for c in detail["contacts"])

    accuracy = operator.get(f"/robots/{name}/accuracy").json()["estimate"]
    assert accuracy is not None and accuracy["tcp_error_mm"] == accuracy["tcp_error_m"] * 1e3
    metrics = operator.get("/metrics")
    assert metrics.headers["content-type"].startswith("text/plain")
    outcome = served["state"]
    assert (
        _metric(metrics.text, "zerocal_runs_total", robot=name, kind="calibration", outcome=outcome)
        == 1.0
    )
    assert _metric(metrics.text, "zerocal_tcp_error_meters", robot=name) == accuracy["tcp_error_m"]
    audit = operator.get(f"/robots/{name}/audit").json()["entries"]
    assert [(e["who"], e["action"]) for e in audit] == [
        ("operator-token", "POST /robots/{name}/calibrations"),
        ("controller-token", "PUT /robots/{name}/plan"),
    ]
    assert audit[0]["detail"]["run"] == run_id
