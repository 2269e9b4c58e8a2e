"""API tokens and the audit log: who may use the interfaces, and what they wrote.

A token is 32 random bytes (``secrets.token_urlsafe``), prefixed ``zc_`` so
that a leaked one is recognisable in a log or a repository. It is shown once
at :func:`add_token`; the store keeps only its sha256 (a secret of 256 bits
needs no slow hash: there is nothing to guess). A token has one
:class:`~service.store.models.TokenRole`; the OPC UA server takes the token
as the password of the user of the token's name, so both interfaces share
one set of credentials. Revoking keeps the row (the audit names it).

The caller owns the transaction (as :mod:`service.store.registry`).
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from calibration.errors import InputError
from service.core.clock import Clock
from service.store.models import NAME_LENGTH, ApiToken, AuditEntry, TokenRole

PREFIX = "zc_"
TOKEN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._@-]*")
# What each role may do, beyond the roles below it.
GRANTS: Mapping[TokenRole, frozenset[TokenRole]] = {
    TokenRole.READ: frozenset({TokenRole.READ}),
    TokenRole.CONTROLLER: frozenset({TokenRole.READ, TokenRole.CONTROLLER}),
    TokenRole.OPERATOR: frozenset({TokenRole.READ, TokenRole.OPERATOR}),
}


class TokenError(InputError):
    """A token request that cannot be served: a bad or taken name, an unknown role or token."""


@dataclass(frozen=True, kw_only=True)
class TokenRecord:
    """A token as listed: never its secret."""

    name: str
    role: TokenRole
    created_at: datetime
    revoked_at: datetime | None

    def allows(self, needed: TokenRole) -> bool:
        """Return whether this token's role may do what ``needed`` may."""
        return needed in GRANTS[self.role]

    def to_json(self) -> dict[str, object]:
        """Return the token's name, role and times (ISO 8601 UTC)."""
        return {
            "name": self.name,
            "role": self.role.value,
            "created_at": self.created_at.isoformat(),
            "revoked_at": None if self.revoked_at is None else self.revoked_at.isoformat(),
        }


def secret_hash(secret: str) -> str:
    """Return the sha256 (hex) the store keeps of ``secret``."""
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


def role_of(text: str) -> TokenRole:
    """Return the role named ``text``; a clear error naming the roles otherwise."""
    try:
        return TokenRole(text)
    except ValueError:
        allowed = ", ".join(r.value for r in TokenRole)
        raise TokenError("--role", f"unknown role {text!r}; expected one of {allowed}") from None


def add_token(
    session: Session, name: str, role: TokenRole, *, clock: Clock
) -> tuple[TokenRecord, str]:
    """Store a new token ``name`` of ``role``; return its record and the secret (shown once)."""
    if len(name) > NAME_LENGTH or not TOKEN_NAME.fullmatch(name):
        raise TokenError(
            f"token {name!r}",
            f"a name is letters, digits and . _ @ - (starting with a letter or digit), "
            f"at most {NAME_LENGTH} characters",
        )
    if session.scalar(select(ApiToken.id).where(ApiToken.name == name)) is not None:
        raise TokenError(f"token {name!r}", "a token of this name exists (revoked ones too)")
    secret = PREFIX + secrets.token_urlsafe(32)
    row = ApiToken(
        name=name,
        role=role.value,
        secret_sha256=secret_hash(secret),
        created_at=clock(),
        revoked_at=None,
    )
    session.add(row)
    session.flush()
    return _record(row), secret


def tokens(session: Session) -> list[TokenRecord]:
    """Return every token, revoked ones too, by name."""
    return [_record(r) for r in session.scalars(select(ApiToken).order_by(ApiToken.name))]


def revoke(session: Session, name: str, *, clock: Clock) -> TokenRecord:
    """Revoke token ``name`` (it stops working at once); refuses an unknown or revoked one."""
    row = session.scalar(select(ApiToken).where(ApiToken.name == name))
    if row is None:
        raise TokenError(f"token {name!r}", "no token of this name in the store")
    if row.revoked_at is not None:
        raise TokenError(f"token {name!r}", f"revoked already at {row.revoked_at.isoformat()}")
    row.revoked_at = clock()
    session.flush()
    return _record(row)


def authenticate(session: Session, secret: str) -> TokenRecord | None:
    """Return the live token whose secret is ``secret``; None for an unknown or revoked one."""
    if not secret.startswith(PREFIX):
        return None
    digest = secret_hash(secret)
    row = session.scalar(select(ApiToken).where(ApiToken.secret_sha256 == digest))
    if row is None or row.revoked_at is not None:
        return None
    # The lookup was by the hash; compare again in constant time all the same.
    return _record(row) if hmac.compare_digest(row.secret_sha256, digest) else None


def authenticate_user(session: Session, name: str, secret: str) -> TokenRecord | None:
    """Return the live token ``name`` if ``secret`` is its secret (OPC UA's user and password)."""
    record = authenticate(session, secret)
    return record if record is not None and record.name == name else None


# -- the audit log -----------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class AuditRecord:
    """One write through an interface."""

    at: datetime
    who: str
    role: str
    action: str
    robot: str | None
    detail: dict[str, Any]

    def to_json(self) -> dict[str, object]:
        """Return the entry with its time in ISO 8601 UTC."""
        return {
            "at": self.at.isoformat(),
            "who": self.who,
            "role": self.role,
            "action": self.action,
            "robot": self.robot,
            "detail": self.detail,
        }


def record_write(
    session: Session,
    token: TokenRecord,
    action: str,
    *,
    robot: str | None,
    detail: Mapping[str, Any],
    clock: Clock,
) -> None:
    """Append a write by ``token`` to the audit log (in the caller's transaction)."""
    session.add(
        AuditEntry(
            at=clock(),
            who=token.name,
            role=token.role.value,
            action=action[:64],
            robot=robot,
            detail=dict(detail),
        )
    )
    session.flush()


def audit(session: Session, *, robot: str | None = None, limit: int = 100) -> list[AuditRecord]:
    """Return the latest ``limit`` audit entries (of ``robot`` if given), newest first."""
    query = select(AuditEntry).order_by(AuditEntry.at.desc(), AuditEntry.id.desc()).limit(limit)
    if robot is not None:
        query = query.where(AuditEntry.robot == robot)
    return [
        AuditRecord(
            at=r.at, who=r.who, role=r.role, action=r.action, robot=r.robot, detail=r.detail
        )
        for r in session.scalars(query)
    ]


def _record(row: ApiToken) -> TokenRecord:
    return TokenRecord(
        name=row.name,
        role=TokenRole(row.role),
        created_at=row.created_at,
        revoked_at=row.revoked_at,
    )
