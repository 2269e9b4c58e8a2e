"""The status read model: state and accuracy as the API, OPC UA and the metrics show them."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

from service.commands.robot import robot_add
from service.commands.schedule import robot_plan
from service.config.settings import RobotPolicy
from service.runs.context import open_store
from service.runs.controller_inputs import report_event, report_observation
from service.runs.monitor import Monitor
from service.runs.status import AccuracyCache, RobotActivity, accuracy_now, robot_status
from tests.support.cells import EXAMPLE

T0 = datetime(2026, 12, 19, 6, 0, tzinfo=UTC)


def _iso(t: datetime) -> str:
    return t.isoformat().replace("+00:00", "Z")


def test_state_and_accuracy_follow_the_store(tmp_path: Path):
    now = [T0]
    plan = tmp_path / "plan.json"
    plan.write_text(
        json.dumps(
            {
                "robot": "cell1",
                "horizon": {"start": _iso(T0), "end": _iso(T0 + timedelta(hours=8))},
                "jobs": [
                    {
                        "id": "J1",
                        "start": _iso(T0 + timedelta(hours=1)),
                        "end": _iso(T0 + timedelta(hours=2)),
                    }
                ],
            }
        ),
        encoding="utf-8",
    )
    policy = RobotPolicy(threshold_m=0.5e-3, risk=0.05, horizon_s=8 * 3600.0)
    with open_store(
        f"sqlite:///{tmp_path / 'z.db'}", environ={}, config={}, clock=lambda: now[0]
    ) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        robot_plan(store, "cell1", plan)
        monitor = Monitor(store.sessions)
        with store.sessions() as session:
            fresh = robot_status(session, monitor, "cell1", policy, T0)
        assert fresh.state == RobotActivity.IDLE and fresh.accuracy is None
        assert fresh.active.version == 0
        report_event(store, monitor, "cell1", "power_cycle", at=None, who="plc")
        with store.sessions() as session:
            later = T0 + timedelta(hours=1, minutes=30)
            busy = robot_status(session, monitor, "cell1", policy, later)
        assert busy.state == RobotActivity.IN_PRODUCTION
        accuracy = busy.accuracy
        assert accuracy is not None and accuracy.t == later and accuracy.estimated_at == T0
        assert accuracy.upper_bound_m == accuracy.tcp_error_m + 2 * accuracy.tcp_error_std_m
        assert 0.0 <= accuracy.probability_over_threshold <= 1.0
        doc = busy.to_json()
        assert doc["state"] == "in_production" and doc["active_version"]["version"] == 0
        assert json.loads(json.dumps(doc)) == doc  # JSON-ready
        report_event(store, monitor, "cell1", "collision", at=None, who="plc")
        with store.sessions() as session:
            knocked = robot_status(session, monitor, "cell1", policy, T0 + timedelta(minutes=1))
        assert knocked.state == RobotActivity.ALERT and knocked.alerts[0].kind == "knock"
        assert knocked.accuracy is not None
        assert knocked.accuracy.tcp_error_std_m > accuracy.tcp_error_std_m


def test_the_accuracy_cache_sees_every_write_and_reuses_an_answer_only_within_its_bound(
    tmp_path: Path,
):
    url = f"sqlite:///{tmp_path / 'z.db'}"
    policy = RobotPolicy(threshold_m=0.5e-3, risk=0.05, horizon_s=8 * 3600.0)
    cache = AccuracyCache(reuse_s=1.0)
    clock = [T0]
    with open_store(url, environ={}, config={}, clock=lambda: clock[0]) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        monitor = Monitor(store.sessions)

        def both(now: datetime, chosen: RobotPolicy = policy):
            with store.sessions() as session:
                cached = accuracy_now(session, monitor, "cell1", chosen, now, cache=cache)
                fresh = accuracy_now(session, monitor, "cell1", chosen, now)
            return cached, fresh

        assert both(T0) == (None, None)  # no estimate yet
        report_event(store, monitor, "cell1", "power_cycle", at=None, who="plc")
        now = clock[0] = T0 + timedelta(hours=1)
        first, fresh = both(now)
        assert first is not None and first == fresh and first.t == now
        # A write through this process (an observation far off: a knock) is seen at once.
        report_observation(store, monitor, "cell1", error_m=0.05, std_m=1e-4, at=now, who="plc")
        second, fresh = both(now)
        assert second == fresh and second is not None
        assert second.tcp_error_m > 2 * first.tcp_error_m
        # A write by another process (its own engine on the file, as the CLI or a
        # second daemon): seen by the next read too.
        with open_store(url, environ={}, config={}, clock=lambda: now) as other:
            report_event(other, Monitor(other.sessions), "cell1", "collision", at=None, who="cli")
        third, fresh = both(now)
        assert third == fresh and third is not None and third != second
        # The answer is reused for a now at most reuse_s after its own, and says its time.
        assert both(now + timedelta(seconds=0.5))[0] is third
        later, fresh = both(now + timedelta(seconds=2))
        assert later == fresh and later is not None and later.t == now + timedelta(seconds=2)
        earlier, fresh = both(now)  # a clock that went back: computed for its now
        assert earlier == fresh and earlier is not None and earlier.t == now
        other_policy = RobotPolicy(threshold_m=1e-3, risk=0.05, horizon_s=8 * 3600.0)
        stricter, fresh = both(now, other_policy)
        assert stricter == fresh and stricter is not None and stricter.threshold_m == 1e-3
