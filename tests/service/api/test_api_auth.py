"""Tokens and roles over real HTTP: 401 without a live token, 403 for a wrong role, no write.

Every operation of the published OpenAPI document but ``/health`` is tried
without a token; every write with an unknown, a revoked, a read-only and the
other write role's token, and then with the right one (so the refusals were
the token's, not the body's). What a refusal leaves in the store is compared
with what was there before: nothing.
"""

from __future__ import annotations

import time
from datetime import timedelta

import pytest
from sqlalchemy import func, select

from service.api.auth import TOKEN_TRUST_S
from service.store import registry, tokens
from service.store.models import (
    AccuracyEstimate,
    ApiToken,
    AuditEntry,
    PlannedJob,
    Run,
    TokenRole,
)
from tests.service.api.conftest import T0, Live
from tests.support.versions import candidate


def _plan(name: str) -> dict:
    start, end = T0, T0 + timedelta(hours=8)
    return {
        "robot": name,
        "horizon": {"start": start.isoformat(), "end": end.isoformat()},
        "jobs": [
            {
                "id": "J1",
                "start": start.isoformat(),
                "end": (start + timedelta(hours=1)).isoformat(),
            }
        ],
    }


def _writes(name: str) -> list[tuple[str, str, dict, str]]:
    """Return every write: method, path, a valid body, the role that may make it."""
    return [
        ("PUT", f"/robots/{name}/plan", _plan(name), "controller"),
        ("POST", f"/robots/{name}/events", {"kind": "protective_stop"}, "controller"),
        ("POST", f"/robots/{name}/observations", {"error_m": 1e-4, "std_m": 5e-5}, "controller"),
        ("POST", f"/robots/{name}/calibrations", {"reason": "tool changed"}, "operator"),
        ("POST", f"/robots/{name}/versions/1/activate", {"reason": "inspected"}, "operator"),
        ("POST", f"/robots/{name}/rollback", {"reason": "back"}, "operator"),
    ]


def _footprint(live: Live, name: str) -> tuple:
    """Return what the writes change: audit entries, runs, jobs, estimates, the active version."""
    with live.store.sessions() as session:
        robot_id = registry.robot_row(session, name).id
        counts = tuple(
            session.scalar(select(func.count()).select_from(model).where(where))
            for model, where in (
                (AuditEntry, AuditEntry.robot == name),
                (Run, Run.robot_id == robot_id),
                (PlannedJob, PlannedJob.robot_id == robot_id),
                (AccuracyEstimate, AccuracyEstimate.robot_id == robot_id),
            )
        )
        return (*counts, registry.active_version(session, name).version)


@pytest.fixture(scope="module")
def robot(live: Live) -> str:
    """A robot with a candidate version 1 (to activate)."""
    name = live.add_robot("auth")
    with live.store.sessions.begin() as session:
        candidate(
            session, name, [0.001, 0, 0, 0, 0, 0], live.clock, verdict={"ok": True, "reasons": []}
        )
    return name


def test_every_operation_but_health_needs_a_token(live: Live, robot: str):
    doc = live.client().get("/openapi.json").json()
    anonymous = live.client()
    assert doc["components"]["securitySchemes"]["bearer"] == {
        "type": "http",
        "scheme": "bearer",
        "description": doc["components"]["securitySchemes"]["bearer"]["description"],
    }
    tried = 0
    for path, operations in doc["paths"].items():
        concrete = path.removeprefix("/api/v1").format(name=robot, version=0, run_id=1)
        for method, operation in operations.items():
            reply = anonymous.request(method.upper(), concrete, json={})
            if path == "/api/v1/health":
                assert "security" not in operation
                assert reply.status_code == 200
                continue
            assert operation["security"] == [{"bearer": []}], path
            assert reply.status_code == 401, (method, path, reply.text)
            assert reply.headers["www-authenticate"] == "Bearer"
            assert "token" in reply.json()["detail"]
            tried += 1
    assert tried >= 17  # every GET and write of the issue, the audit and the metrics


def test_every_get_answers_a_read_token(live: Live, robot: str):
    doc = live.client().get("/openapi.json").json()
    reader = live.client("read")
    for path, operations in doc["paths"].items():
        if "get" not in operations:
            continue
        concrete = path.removeprefix("/api/v1").format(name=robot, version=0, run_id=1)
        reply = reader.get(concrete)
        expected = 404 if "{run_id}" in path else 200  # the robot has no run 1
        assert reply.status_code == expected, (path, reply.text)


def test_every_write_refuses_a_bad_or_wrong_role_token_and_writes_nothing(live: Live, robot: str):
    before = _footprint(live, robot)
    unknown = live.client()
    unknown.headers["Authorization"] = "Bearer zc_not-a-token-of-ours"
    not_bearer = live.client()
    not_bearer.headers["Authorization"] = f"Basic {live.secrets['operator']}"
    for method, path, body, role in _writes(robot):
        for client in (live.client(), unknown, not_bearer, live.client("revoked")):
            reply = client.request(method, path, json=body)
            assert reply.status_code == 401, (method, path, reply.text)
            assert reply.headers["www-authenticate"] == "Bearer"
        other = "operator" if role == "controller" else "controller"
        for wrong in ("read", other):
            reply = live.client(wrong).request(method, path, json=body)
            assert reply.status_code == 403, (method, path, wrong, reply.text)
            assert f"needs the {role} role" in reply.json()["detail"]
    assert _footprint(live, robot) == before
    # The same requests with the right role are accepted: the refusals were the token's.
    for method, path, body, role in _writes(robot):
        reply = live.client(role).request(method, path, json=body)
        assert reply.status_code < 300, (method, path, reply.text)
    entries = live.client("read").get(f"/robots/{robot}/audit").json()["entries"]
    assert sorted(e["who"] for e in entries) == ["controller-token"] * 3 + ["operator-token"] * 3
    assert {e["role"] for e in entries if e["who"] == "operator-token"} == {"operator"}


def test_health_needs_no_token_and_names_the_database(live: Live):
    reply = live.client().get("/health")
    assert reply.status_code == 200
    assert reply.json() == {"status": "ok", "database": "ok"}


def test_a_revoked_token_is_refused_once_its_trust_has_run_out(live: Live):
    # A live token is trusted for TOKEN_TRUST_S after a lookup (service.api.auth.TokenCache);
    # the cache's clock is moved here instead of waiting for it.
    cache = live.app.state.zerocal.tokens
    offset = [0.0]
    cache.clock = lambda: time.monotonic() + offset[0]
    try:
        with live.store.sessions.begin() as session:
            _, secret = tokens.add_token(session, "soon-revoked", TokenRole.READ, clock=live.clock)
        client = live.client()
        client.headers["Authorization"] = f"Bearer {secret}"
        assert client.get("/robots").status_code == 200
        with live.store.sessions.begin() as session:
            tokens.revoke(session, "soon-revoked", clock=live.clock)
        offset[0] += TOKEN_TRUST_S
        reply = client.get("/robots")
        assert reply.status_code == 401 and reply.json()["detail"] == "unknown or revoked token"
        assert client.get("/robots").status_code == 401  # a refusal is not kept either way
    finally:
        cache.clock = time.monotonic


def test_a_refusal_is_not_remembered(live: Live):
    # An unknown secret is looked up again at every request: once the store knows it
    # (a token added by another process), it works at once.
    secret = "zc_" + "k" * 43
    client = live.client()
    client.headers["Authorization"] = f"Bearer {secret}"
    assert client.get("/robots").status_code == 401
    with live.store.sessions.begin() as session:
        session.add(
            ApiToken(
                name="added-later",
                role=TokenRole.READ.value,
                secret_sha256=tokens.secret_hash(secret),
                created_at=live.clock(),
                revoked_at=None,
            )
        )
    assert client.get("/robots").status_code == 200
