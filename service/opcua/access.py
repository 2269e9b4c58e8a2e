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

A user may also log in with an X509 user certificate mapped to a token's
name (``[opcua.certificate_users]``): asyncua checks the token's signature
(the client holds the key) and hands the certificate to the user manager,
which gives the session that token's role while the token is live and the
certificate within its validity. asyncua hands the user manager the secure
channel's client certificate for an anonymous session too (internal_session.py,
``activate_session``), and nothing tells the two apart: an anonymous session
over a channel whose certificate is a user's gets that user (the client has
proven it holds that certificate's key either way), and an X509 token of an
unknown certificate is taken as anonymous where anonymous is allowed. With a
trust list, the logins by user name and the anonymous ones have the channel's
certificate checked again here (``channel_check``, see
:mod:`service.opcua.trust`).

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from asyncua import ua
from asyncua.crypto import uacrypto
from asyncua.crypto.permission_rules import SimpleRoleRuleset, User, UserRole
from asyncua.server.user_managers import UserManager
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker

from calibration.errors import InputError
from service.config.certificates import read_certificate, thumbprint
from service.core.clock import Clock, utc_now
from service.store.models import TokenRole
from service.store.tokens import TokenRecord, authenticate_user, tokens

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
    certificate: bytes | None = field(default=None, repr=False)  # an X509 login's (DER)


@dataclass(frozen=True, kw_only=True)
class CertificateLogin:
    """A user certificate of ``[opcua.certificate_users]``: the token name it logs in as."""

    name: str
    certificate: x509.Certificate


def certificate_logins(paths: Mapping[str, Path]) -> dict[bytes, CertificateLogin]:
    """Return the user certificates by their DER bytes; InputError naming a file not one."""
    logins: dict[bytes, CertificateLogin] = {}
    for name, path in paths.items():
        try:
            certificate = read_certificate(path)
        except ValueError as exc:
            raise InputError(path, f"not a user certificate of {name!r}: {exc}") from exc
        der = certificate.public_bytes(serialization.Encoding.DER)
        logins[der] = CertificateLogin(name=name, certificate=certificate)
    return logins


class AccessDenied(Exception):
    """A call the calling user may not make (mapped to BadUserAccessDenied)."""


class TokenUserManager(UserManager):
    """asyncua's user manager over the store's tokens (see the module docstring)."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        anonymous: str,
        certificate_users: Mapping[bytes, CertificateLogin] | None = None,
        *,
        channel_check: Callable[[bytes | None], str | None] | None = None,
        wall_clock: Clock = utc_now,  # a certificate's validity is wall time, as asyncua checks it
    ) -> None:
        """``certificate_users``: the X509 logins, by certificate (:func:`certificate_logins`).

        ``channel_check``: the trust list's check of the secure channel's
        certificate (the reason it is refused, or None), for the logins by
        user name and the anonymous ones, where asyncua hands that
        certificate to :meth:`get_user`.
        """
        if anonymous not in ANONYMOUS_MODES:
            raise ValueError(f"anonymous must be one of {ANONYMOUS_MODES}, got {anonymous!r}")
        self.sessions = sessions
        self.anonymous = anonymous
        self.certificate_users = dict(certificate_users or {})
        self.channel_check = channel_check
        self.wall_clock = wall_clock

    def get_user(
        self,
        iserver: Any,
        username: str | None = None,
        password: str | None = None,
        certificate: Any = None,
    ) -> User | None:
        """Return the session's user; None refuses the session (BadUserAccessDenied)."""
        if username is None:
            # Anonymous or an X509 user token (see the module docstring).
            login = self._login_of(certificate)
            if login is not None:
                return self._certificate_user(login)
            if self.anonymous != "read" or not self._channel_passes(certificate):
                return None
            return TokenUser(role=UserRole.Anonymous)
        if not self._channel_passes(certificate):
            return None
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

    def _channel_passes(self, certificate: Any) -> bool:
        """Return whether the secure channel's certificate passes the trust list (if one)."""
        if self.channel_check is None:
            return True
        return self.channel_check(certificate if isinstance(certificate, bytes) else None) is None

    def _login_of(self, certificate: Any) -> CertificateLogin | None:
        """Return the login of ``certificate`` (DER, a chain's first counts), None if none."""
        if not self.certificate_users or not isinstance(certificate, bytes) or not certificate:
            return None
        try:
            first = uacrypto.x509_from_der(certificate)
        except ValueError:  # not a certificate: asyncua verified a signature with it, so rare
            return None
        return self.certificate_users.get(first.public_bytes(serialization.Encoding.DER))

    def _certificate_user(self, login: CertificateLogin) -> TokenUser | None:
        """Return the user of ``login`` if its token is live and its certificate valid now."""
        now = self.wall_clock()
        cert = login.certificate
        refused = None
        if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
            refused = "the user certificate is outside its validity"
        else:
            try:
                with self.sessions() as session:
                    token = live_token(session, login.name)
            except SQLAlchemyError as exc:
                log.error(
                    "OPC UA login refused: store unavailable",
                    extra={"event": "opcua_login", "user": login.name, "error": str(exc)},
                )
                return None
            if token is None:
                refused = "no live token of the certificate's user name (unknown or revoked)"
        if refused is not None:
            log.warning(
                f"OPC UA login refused: {refused}",
                extra={
                    "event": "opcua_login",
                    "user": login.name,
                    "thumbprint": thumbprint(cert),
                },
            )
            return None
        assert token is not None
        der = cert.public_bytes(serialization.Encoding.DER)
        return TokenUser(role=UserRole.User, name=token.name, token=token, certificate=der)


def live_token(session: Session, name: str) -> TokenRecord | None:
    """Return the token ``name`` if it exists and is not revoked (a certificate login's check)."""
    for record in tokens(session):
        if record.name == name:
            return record if record.revoked_at is None else None
    return None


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
        if user.certificate is not None:  # an X509 login: its token must still be live
            live = live_token(session, token.name)
        else:
            live = authenticate_user(session, token.name, user.secret)
    if live is None:
        raise AccessDenied(f"the token of user {token.name!r} was revoked")
    return live
