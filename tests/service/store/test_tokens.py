"""API tokens and the audit log on both backends: the secret is shown once and never stored."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import select, text
from sqlalchemy.engine import Engine
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.store import tokens
from service.store.models import ApiToken, TokenRole

T0 = datetime(2026, 12, 19, 6, 0, tzinfo=UTC)


def _clock(*times: datetime):
    queue = list(times)
    return lambda: queue.pop(0)


def test_a_token_authenticates_until_revoked_and_only_its_hash_is_kept(migrated: Engine):
    with Session(migrated) as session, session.begin():
        record, secret = tokens.add_token(session, "cell-a", TokenRole.CONTROLLER, clock=_clock(T0))
    assert secret.startswith("zc_") and len(secret) > 40
    assert record.to_json() == {
        "name": "cell-a",
        "role": "controller",
        "created_at": T0.isoformat(),
        "revoked_at": None,
    }
    with Session(migrated) as session:
        row = session.scalars(select(ApiToken)).one()
        assert secret not in (row.name, row.secret_sha256, row.role)
        assert row.secret_sha256 == tokens.secret_hash(secret)
        found = tokens.authenticate(session, secret)
        assert found is not None and found.name == "cell-a"
        assert found.allows(TokenRole.CONTROLLER) and found.allows(TokenRole.READ)
        assert not found.allows(TokenRole.OPERATOR)
        assert tokens.authenticate(session, secret[:-1] + "x") is None
        assert tokens.authenticate(session, "not-a-token") is None
        assert tokens.authenticate_user(session, "cell-a", secret) == found
        assert tokens.authenticate_user(session, "cell-b", secret) is None
    with Session(migrated) as session, session.begin():
        tokens.revoke(session, "cell-a", clock=_clock(T0 + timedelta(hours=1)))
    with Session(migrated) as session:
        assert tokens.authenticate(session, secret) is None
        (listed,) = tokens.tokens(session)
        assert listed.revoked_at == T0 + timedelta(hours=1)


def test_operator_does_not_include_controller():
    operator = tokens.TokenRecord(
        name="op", role=TokenRole.OPERATOR, created_at=T0, revoked_at=None
    )
    assert operator.allows(TokenRole.OPERATOR) and operator.allows(TokenRole.READ)
    assert not operator.allows(TokenRole.CONTROLLER)


def test_bad_token_requests_are_refused_naming_the_problem(migrated: Engine):
    with Session(migrated) as session, session.begin():
        tokens.add_token(session, "op", TokenRole.OPERATOR, clock=_clock(T0))
    with Session(migrated) as session, session.begin():
        with pytest.raises(tokens.TokenError, match="a token of this name exists"):
            tokens.add_token(session, "op", TokenRole.READ, clock=_clock(T0))
        with pytest.raises(tokens.TokenError, match="a name is letters"):
            tokens.add_token(session, "two words", TokenRole.READ, clock=_clock(T0))
        with pytest.raises(tokens.TokenError, match="no token of this name"):
            tokens.revoke(session, "nobody", clock=_clock(T0))
    with pytest.raises(tokens.TokenError, match="unknown role 'admin'; expected one of read"):
        tokens.role_of("admin")
    with Session(migrated) as session:
        assert [t.name for t in tokens.tokens(session)] == ["op"]


def test_the_audit_log_lists_newest_first_and_cannot_be_changed(migrated: Engine):
    token = tokens.TokenRecord(name="op", role=TokenRole.OPERATOR, created_at=T0, revoked_at=None)
    with Session(migrated) as session, session.begin():
        for minute, robot in ((1, "a"), (2, "b"), (3, "a")):
            tokens.record_write(
                session,
                token,
                "POST /robots/{name}/rollback",
                robot=robot,
                detail={"reason": f"r{minute}"},
                clock=_clock(T0 + timedelta(minutes=minute)),
            )
    with Session(migrated) as session:
        entries = tokens.audit(session, robot="a")
        assert [e.detail["reason"] for e in entries] == ["r3", "r1"]
        assert entries[0].to_json()["who"] == "op"
        assert len(tokens.audit(session, limit=2)) == 2
    for statement in ("UPDATE audit_log SET who = 'x'", "DELETE FROM audit_log"):
        with Session(migrated) as session, pytest.raises(IntegrityError, match="append-only"):
            session.execute(text(statement))
            session.commit()
