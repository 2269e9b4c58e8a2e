"""Who may do what on the OPC UA server: users are the API tokens, roles as over HTTP.

An OPC UA user is a token: the user name is the token's name, the password
its secret (:func:`service.store.tokens.authenticate_user`), so both
interfaces share one set of credentials and one revocation. The roles are
the tokens' (:class:`~service.store.models.TokenRole`): ``read`` browses,
reads and subscribes; ``controller`` may also call ``ReportEvent``;
``operator`` may also call ``ForceCalibration`` (operator does not include
controller). Anonymous sessions, when allowed (``anonymous = "read"``), may
browse, read and subscribe and call nothing; with ``"off"`` the anonymous
identity token is neither offered nor accepted.

asyncua hands a method's callback neither the session nor its user. The
permission ruleset is where it shows both, once per request and in the
connection's own task, just before the request is served (requests of one
connection are served one after the other): :class:`RoleRuleset` refuses
what no session of ours may do (writes, node management) and passes the
user to the method through a context variable (:func:`calling_user`). A
method checks the role itself (:func:`check_role`), so a refusal is that
method's own Bad status, not a fault of the whole request. At each call the
token is checked again in the store: a token revoked after the session was
opened stops writing at once (reads of an open session go on until it
closes).
"""

from __future__ import annotations

import contextvars
import logging
from dataclasses import dataclass, field
from typing import Any

from asyncua import ua
from asyncua.crypto.permission_rules import SimpleRoleRuleset, User, UserRole
from asyncua.server.user_managers import UserManager
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from service.store.models import TokenRole
from service.store.tokens import TokenRecord, authenticate_user

log = logging.getLogger("zerocal.opcua")
ANONYMOUS_MODES = ("read", "off")

# The requests no session may make: the address space is the server's, and
# its variables are written by the refresh alone.
_REFUSED = frozenset(
    ua.NodeId(ua.Int32(i))
    for i in (
        ua.ObjectIds.WriteRequest_Encoding_DefaultBinary,
        ua.ObjectIds.HistoryUpdateRequest_Encoding_DefaultBinary,
        ua.ObjectIds.AddNodesRequest_Encoding_DefaultBinary,
        ua.ObjectIds.DeleteNodesRequest_Encoding_DefaultBinary,
        ua.ObjectIds.AddReferencesRequest_Encoding_DefaultBinary,
        ua.ObjectIds.DeleteReferencesRequest_Encoding_DefaultBinary,
        ua.ObjectIds.RegisterServerRequest_Encoding_DefaultBinary,
        ua.ObjectIds.RegisterServer2Request_Encoding_DefaultBinary,
    )
)
_CALLING: contextvars.ContextVar[User | None] = contextvars.ContextVar(
    "zerocal_opcua_user", default=None
)


@dataclass
class TokenUser(User):
    """A session's user: the token it authenticated with (None: anonymous)."""

    token: TokenRecord | None = None
    secret: str = field(default="", repr=False)  # to check the token again at each write


class AccessDenied(Exception):
    """A call the calling user may not make (mapped to BadUserAccessDenied)."""


class TokenUserManager(UserManager):
    """asyncua's user manager over the store's tokens (see the module docstring)."""

    def __init__(self, sessions: sessionmaker[Session], anonymous: str) -> None:
        if anonymous not in ANONYMOUS_MODES:
            raise ValueError(f"anonymous must be one of {ANONYMOUS_MODES}, got {anonymous!r}")
        self.sessions = sessions
        self.anonymous = anonymous

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: Any = None,
    ) -> User | None:
        """Return the session's user; None refuses the session (BadUserAccessDenied)."""
        if username is None:
            # Anonymous: X509 user tokens are not offered (asyncua rejects them
            # before asking), and ``certificate`` here is the secure channel's.
            return TokenUser(role=UserRole.Anonymous) if self.anonymous == "read" else None
        secret = password or ""
        try:
            with self.sessions() as session:
                token = authenticate_user(session, username, secret)
        except SQLAlchemyError as exc:  # the store is down: no one is let in
            log.error(
                "OPC UA login refused: store unavailable",
                extra={"event": "opcua_login", "user": username, "error": str(exc)},
            )
            return None
        if token is None:
            log.warning(
                "OPC UA login refused: unknown user, wrong password or revoked token",
                extra={"event": "opcua_login", "user": username},
            )
            return None
        return TokenUser(role=UserRole.User, name=token.name, token=token, secret=secret)


class RoleRuleset(SimpleRoleRuleset):
    """Refuses writes and node management; hands the user to the methods."""

    def check_validity(self, user: User, action_type_id: ua.NodeId, body: Any) -> bool:
        """Return whether ``user`` may make a request of type ``action_type_id``."""
        if action_type_id in _REFUSED:
            return False
        _CALLING.set(user)
        return True


def calling_user() -> User | None:
    """Return the user of the request being served (None outside a request)."""
    return _CALLING.get()


def check_role(sessions: sessionmaker[Session], needed: TokenRole, action: str) -> TokenRecord:
    """Return the calling user's live token if its role allows ``needed``; AccessDenied if not."""
    user = calling_user()
    if not isinstance(user, TokenUser) or user.token is None:
        raise AccessDenied(f"{action} needs a user with role {needed.value}; anonymous may not")
    token = user.token
    if not token.allows(needed):
        raise AccessDenied(
            f"{action} needs role {needed.value}; user {token.name!r} has {token.role.value}"
        )
    with sessions() as session:
        live = authenticate_user(session, token.name, user.secret)
    if live is None:
        raise AccessDenied(f"the token of user {token.name!r} was revoked")
    return live
