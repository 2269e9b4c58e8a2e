"""The trust list and X509 users: which client applications and which user certificates get in.

One server (Basic256Sha256 and Aes256Sha256RsaPss, sign and encrypt,
anonymous off) over a SQLite store, with a trust folder made here: a
trusted self-signed client certificate, a CA, an expired certificate, and a
CRL of the CA revoking one it issued; and user certificates mapped to token
names. The clients are asyncua's, on loopback.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from asyncua import Client, ua
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from calibration.errors import InputError
from service.commands.robot import robot_add
from service.config.certificates import thumbprint
from service.opcua.server import APPLICATION_URI, OpcuaServer, OpcuaThread
from service.store import registry
from service.store.models import Run, TokenRole
from service.store.tokens import add_token, revoke
from tests.service.opcua.conftest import Cell, call, robot_node, run, serving
from tests.support.cells import EXAMPLE
from tests.support.certs import Credentials, issue, revocation_list

EXPIRED = (timedelta(days=-3), timedelta(days=-1))


@dataclass(frozen=True)
class Pki:
    """The module's certificates and the trust folder (``trust``) holding some of them."""

    trust: Path
    server: Credentials
    trusted: Credentials  # self-signed, in the folder
    stranger: Credentials  # self-signed, not in it
    expired: Credentials  # in the folder, expired
    ca: Credentials  # in the folder
    issued: Credentials  # issued by the CA, not in the folder itself
    revoked: Credentials  # issued by the CA, in its CRL
    users: dict[str, Credentials]  # the user certificates by token name


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    made = tmp_path_factory.mktemp("pki")
    trust = made / "trusted"
    (trust / "crl").mkdir(parents=True)
    ca = issue(made, "ca", "", ca=True)
    pki = Pki(
        trust=trust,
        server=issue(made, "server", APPLICATION_URI, usage=ExtendedKeyUsageOID.SERVER_AUTH),
        trusted=issue(made, "trusted", "urn:test:trusted"),
        stranger=issue(made, "stranger", "urn:test:stranger"),
        expired=issue(made, "expired", "urn:test:expired", valid=EXPIRED),
        ca=ca,
        issued=issue(made, "issued", "urn:test:issued", issuer=ca),
        revoked=issue(made, "revoked", "urn:test:revoked", issuer=ca),
        users={
            "ana": issue(made, "ana-user", "urn:test:ana"),
            "carl": issue(made, "carl-user", "urn:test:carl"),
            "olga": issue(made, "olga-user", "urn:test:olga"),
            "rita": issue(made, "rita-user", "urn:test:rita", valid=EXPIRED),
        },
    )
    for credentials in (pki.trusted, pki.expired, pki.ca):
        shutil.copy(credentials.certificate_file, trust)
    crl = revocation_list(ca, [pki.revoked])
    (trust / "crl" / "ca.der").write_bytes(crl.public_bytes(serialization.Encoding.DER))
    return pki


@pytest.fixture(scope="module")
def cell(pki: Pki, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    url = f"sqlite:///{tmp_path_factory.mktemp('opcua-trust') / 'store.db'}"
    with serving(
        url,
        anonymous="off",
        certificate=pki.server.certificate_file,
        private_key=pki.server.key_file,
        trusted_certificates=pki.trust,
        certificate_users={name: c.certificate_file for name, c in pki.users.items()},
    ) as served:
        robot_add(served.store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        served.thread.refresh()
        yield served


async def _client(
    cell: Cell,
    pki: Pki,
    application: Credentials,
    *,
    user: str | None = None,
    user_certificate: Credentials | None = None,
    uri: str | None = None,
) -> Client:
    """Return a client of ``application`` (its certificate on the channel), not connected.

    ``user``: a user name and its token; ``user_certificate``: an X509 user login.
    """
    client = Client(cell.endpoint, timeout=10)
    client.application_uri = application.uri if uri is None else uri
    if user is not None:
        client.set_user(user)
        client.set_password(cell.secrets[user])
    await client.set_security(
        SecurityPolicyBasic256Sha256,
        certificate=str(application.certificate_file),
        private_key=str(application.key_file),
        server_certificate=str(pki.server.certificate_file),
    )
    if user_certificate is not None:
        await client.load_client_certificate(str(user_certificate.certificate_file))
        await client.load_private_key(str(user_certificate.key_file))
    return client


def _refusal(coroutine: Any) -> str:
    """Return the name of the Bad status that ``coroutine`` fails with."""
    with pytest.raises(ua.UaStatusCodeError) as refused:
        run(coroutine)
    return ua.StatusCode(refused.value.code).name


def test_a_trusted_client_reads_the_variables_over_basic256sha256_sign_and_encrypt(cell, pki):
    async def main(application: Credentials) -> tuple[str, float, str]:
        client = await _client(cell, pki, application, user="rita")
        async with client:
            idx, node = await robot_node(client, "cell1")
            state = await (await node.get_child(f"{idx}:CalibrationState")).read_value()
            threshold = await (await node.get_child(f"{idx}:ThresholdMm")).read_value()
            return state, threshold, client.security_policy.URI

    state, threshold, policy = run(main(pki.trusted))
    assert (state, threshold) == ("idle", 0.5)
    assert policy.endswith("#Basic256Sha256")
    # A certificate issued by a CA of the folder passes though it is not there itself.
    assert run(main(pki.issued))[:2] == ("idle", 0.5)


@pytest.mark.parametrize(
    ("who", "uri", "status"),
    [
        ("stranger", None, "BadCertificateUntrusted"),
        ("expired", None, "BadCertificateTimeInvalid"),
        ("revoked", None, "BadCertificateRevoked"),
        ("trusted", "urn:test:not-its-uri", "BadCertificateUriInvalid"),
    ],
)
def test_a_client_off_the_trust_list_is_refused_and_logged(
    cell, pki, caplog: pytest.LogCaptureFixture, who: str, uri: str | None, status: str
):
    application: Credentials = getattr(pki, who)

    async def main() -> None:
        client = await _client(cell, pki, application, user="rita", uri=uri)
        async with client:
            await client.nodes.objects.read_browse_name()

    with caplog.at_level(logging.WARNING, logger="zerocal.opcua"):
        assert _refusal(main()) == status
    refused = [r for r in caplog.records if getattr(r, "event", None) == "opcua_client_refused"]
    assert [(r.thumbprint, r.status) for r in refused] == [  # type: ignore[attr-defined]
        (thumbprint(application.certificate), status)
    ]
    assert refused[0].subject == f"CN={who}"  # type: ignore[attr-defined]


@pytest.mark.parametrize("named", ["trusted", "none"])
def test_a_client_naming_a_certificate_not_its_channels_is_refused(
    cell, pki, caplog: pytest.LogCaptureFixture, named: str
):
    """A fault injected: CreateSession names a trusted certificate (public) or none.

    asyncua validates the named one only, so the channel's own certificate
    (the stranger's) is checked again when the session is activated.
    """
    certificate = pki.trusted.der if named == "trusted" else None

    async def main() -> None:
        client = await _client(cell, pki, pki.stranger, user="rita", uri=pki.trusted.uri)
        create_session = client.uaclient.create_session

        async def naming(params: ua.CreateSessionParameters) -> ua.CreateSessionResult:
            params.ClientCertificate = certificate
            return await create_session(params)

        client.uaclient.create_session = naming  # type: ignore[method-assign]
        async with client:
            await client.nodes.objects.read_browse_name()

    with caplog.at_level(logging.WARNING, logger="zerocal.opcua"):
        assert _refusal(main()) == "BadUserAccessDenied"
    refused = [r for r in caplog.records if getattr(r, "event", None) == "opcua_client_refused"]
    assert [r.thumbprint for r in refused] == [thumbprint(pki.stranger.certificate)]  # type: ignore[attr-defined]


def test_the_endpoints_offer_user_name_and_certificate_logins(cell):
    async def main() -> list[ua.EndpointDescription]:
        return await Client(cell.endpoint, timeout=10).connect_and_get_server_endpoints()

    tokens = {t.TokenType for e in run(main()) for t in e.UserIdentityTokens}
    assert tokens == {ua.UserTokenType.UserName, ua.UserTokenType.Certificate}


def test_a_user_certificate_logs_in_with_its_tokens_role(cell, pki):
    async def force(user: str) -> ua.CallMethodResult:
        client = await _client(cell, pki, pki.trusted, user_certificate=pki.users[user])
        async with client:
            return await call(client, "cell1", "ForceCalibration", f"by {user}'s certificate")

    assert force_status(run(force("ana"))) == "Good"
    assert force_status(run(force("carl"))) == "BadUserAccessDenied"  # a controller
    with cell.store.sessions() as session:
        robot_id = registry.robot_row(session, "cell1").id
        runs = session.query(Run).filter(Run.robot_id == robot_id).all()
    assert [(r.kind, r.requester) for r in runs] == [("calibration", "ana")]


def force_status(result: ua.CallMethodResult) -> str:
    """Return the name of a method call's status."""
    return ua.StatusCode(result.StatusCode.value).name


def test_revoking_the_token_refuses_its_certificate(cell, pki):
    async def login() -> Client:
        client = await _client(cell, pki, pki.trusted, user_certificate=pki.users["olga"])
        await client.connect()
        return client

    async def before_the_token() -> None:
        await (await login()).disconnect()

    assert _refusal(before_the_token()) == "BadUserAccessDenied"  # no token "olga" yet
    with cell.store.sessions.begin() as session:
        add_token(session, "olga", TokenRole.CONTROLLER, clock=cell.clock)

    async def revoked_in_session() -> tuple[str, str]:
        client = await login()
        try:
            allowed = await call(client, "cell1", "ReportEvent", "power_cycle")
            with cell.store.sessions.begin() as session:
                revoke(session, "olga", clock=cell.clock)
            after = await call(client, "cell1", "ReportEvent", "power_cycle")
        finally:
            await client.disconnect()
        return force_status(allowed), force_status(after)

    assert run(revoked_in_session()) == ("Good", "BadUserAccessDenied")
    assert _refusal(before_the_token()) == "BadUserAccessDenied"  # and no new session


def test_an_unknown_or_expired_user_certificate_is_refused(cell, pki):
    async def main(user_certificate: Credentials) -> None:
        client = await _client(cell, pki, pki.trusted, user_certificate=user_certificate)
        async with client:
            await client.nodes.objects.read_browse_name()

    assert _refusal(main(pki.stranger)) == "BadUserAccessDenied"  # mapped to no one
    assert _refusal(main(pki.users["rita"])) == "BadUserAccessDenied"  # rita's, expired


def test_a_bad_trust_folder_fails_the_start_naming_it(cell, pki, tmp_path: Path):
    def start(**options: Any) -> None:
        server = OpcuaServer(cell.store, cell.config, monitor=cell.monitor, port=0, **options)
        OpcuaThread(server).start().stop()  # stops it if it did start: the test fails below

    credentials = {"certificate": pki.server.certificate_file, "private_key": pki.server.key_file}
    with pytest.raises(InputError, match=r"nowhere: no such folder"):
        start(trusted_certificates=tmp_path / "nowhere", **credentials)
    (tmp_path / "notes.pem").write_text("not a certificate", encoding="utf-8")
    with pytest.raises(InputError, match=r"notes\.pem: not a certificate in PEM"):
        start(trusted_certificates=tmp_path, **credentials)
    with pytest.raises(ValueError, match="need the server's certificate"):
        start(trusted_certificates=pki.trust)


def test_without_a_trust_list_a_warning_says_clients_are_not_checked(
    cell, pki, caplog: pytest.LogCaptureFixture
):
    server = OpcuaServer(
        cell.store,
        cell.config,
        monitor=cell.monitor,
        port=0,
        certificate=pki.server.certificate_file,
        private_key=pki.server.key_file,
    )
    with caplog.at_level(logging.WARNING, logger="zerocal.opcua"):
        OpcuaThread(server).start().stop()
    events = [getattr(r, "event", None) for r in caplog.records]
    assert events.count("opcua_clients_unchecked") == 1
