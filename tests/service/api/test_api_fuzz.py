"""Fuzzing: schemathesis over every operation of the published document, against the live server.

Cases come from the OpenAPI document the server publishes (positive: data the
schema allows; negative: data it forbids), are sent over real HTTP to the
uvicorn on loopback with a valid token of the role each operation needs, and
every response is checked: no 5xx, a status the document declares, the
declared content type, a body that conforms to the declared schema. Half the
cases name the module's real robot (which has a plan, estimates and a second
version), so the routes are exercised past the 404 of an unknown name.
Bounded: a few examples per operation and mode, derandomised (the same cases
every run), no example database.
"""

from __future__ import annotations

from datetime import timedelta

import hypothesis.strategies as st
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

from monitors.drift import FORMAT
from service.store import history, registry
from tests.service.api.conftest import T0, Live
from tests.support.versions import candidate

EXAMPLES = {GenerationMode.POSITIVE: 8, GenerationMode.NEGATIVE: 6}
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]
CONTROLLER_PATHS = ("/plan", "/events", "/observations")


@pytest.fixture(scope="module")
def robot(live: Live) -> str:
    """A robot with a plan, a day of estimates, a reported event and a candidate version."""
    name = live.add_robot("fuzz")
    start = T0.isoformat()
    plan = {
        "robot": name,
        "horizon": {"start": start, "end": (T0 + timedelta(hours=8)).isoformat()},
        "jobs": [{"id": "J1", "start": start, "end": (T0 + timedelta(hours=1)).isoformat()}],
    }
    assert live.client("controller").put(f"/robots/{name}/plan", json=plan).status_code == 200
    rows = [(T0 + timedelta(minutes=k), 1e-4, 1e-5, {}) for k in range(300)]
    with live.store.sessions.begin() as session:
        history.add_estimates(session, registry.robot_row(session, name).id, rows, FORMAT)
        candidate(session, name, [0.001, 0, 0, 0, 0, 0], live.clock)
    live.clock.now = T0 + timedelta(hours=5)
    event = {"kind": "power_cycle"}
    assert live.client("controller").post(f"/robots/{name}/events", json=event).status_code == 201
    return name


@pytest.mark.parametrize("mode", list(EXAMPLES), ids=lambda m: m.value)
def test_no_operation_answers_5xx_or_off_its_schema(live: Live, robot: str, mode: GenerationMode):
    document = live.client().get("/openapi.json").json()
    schema = schemathesis.openapi.from_dict(document)
    root = live.base.removesuffix("/api/v1")
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 18
    for operation in operations:
        declared = document["paths"][operation.path][operation.method.lower()]
        if mode == GenerationMode.NEGATIVE and not (
            declared.get("parameters") or declared.get("requestBody")
        ):
            continue  # nothing to give wrong (GET /robots, /metrics, /health)
        role = "controller" if operation.path.endswith(CONTROLLER_PATHS) else "operator"
        _fuzz(operation, mode, root, {"Authorization": f"Bearer {live.secrets[role]}"}, robot)


def _fuzz(operation, mode: GenerationMode, root: str, headers: dict[str, str], robot: str) -> None:
    """Send ``operation``'s generated cases to the server at ``root``; check each response."""

    @settings(
        max_examples=EXAMPLES[mode],
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    @given(case=operation.as_strategy(mode), real=st.booleans())
    def exercise(case, real: bool) -> None:
        if real and case.path_parameters and "name" in case.path_parameters:
            case.path_parameters["name"] = robot
        response = case.call(base_url=root, headers=headers)
        case.validate_response(response, checks=CHECKS, headers=headers)

    exercise()
