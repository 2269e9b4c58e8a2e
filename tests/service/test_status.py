"""The status read model: state and accuracy as the API, OPC UA and the metrics show them."""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

from service.commands.robot import open_store, robot_add
from service.commands.schedule import robot_plan
from service.config import RobotPolicy
from service.controller_inputs import report_event
from service.monitoring import Monitor
from service.status import RobotState, robot_status
from tests.cells import EXAMPLE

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
        assert fresh.state == RobotState.IDLE and fresh.accuracy is None
        assert fresh.active.version == 0
        report_event(store, monitor, "cell1", "power_cycle", at=None, who="plc")
        with store.sessions() as session:
            later = T0 + timedelta(hours=1, minutes=30)
            busy = robot_status(session, monitor, "cell1", policy, later)
        assert busy.state == RobotState.IN_PRODUCTION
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
        assert knocked.state == RobotState.ALERT and knocked.alerts[0].kind == "knock"
        assert knocked.accuracy is not None
        assert knocked.accuracy.tcp_error_std_m > accuracy.tcp_error_std_m
