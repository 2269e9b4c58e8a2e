"""Who gets in, and what refuses to start: a server with a certificate and anonymous off.

The server serves Basic256Sha256 and Aes256Sha256RsaPss (sign and encrypt)
with a self-signed certificate made here, and no anonymous sessions; the
clients have certificates of their own. The store is a SQLite file (the
server tests run on PostgreSQL too).
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from asyncua import Client, ua
from asyncua.crypto import cert_gen
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from calibration.errors import InputError
from service.commands.robot import robot_add
from service.opcua.server import APPLICATION_URI, OpcuaServer, OpcuaThread
from service.store import registry
from service.store.models import Run
from service.store.tokens import revoke
from tests.service.opcua.conftest import Cell, call, connected, robot_node, run, serving
from tests.support.cells import EXAMPLE


def _credentials(folder: Path, name: str, uri: str, usage: x509.ObjectIdentifier) -> Path:
    """Write ``name``.pem and ``name``-key.pem (self-signed, for ``uri``); return the first."""
    key = cert_gen.generate_private_key()
    certificate = cert_gen.generate_self_signed_app_certificate(
        key,
        name,
        {},
        [
            x509.UniformResourceIdentifier(uri),
            x509.DNSName("localhost"),
            x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
        ],
        [usage],
        days=2,
    )
    (folder / f"{name}.pem").write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    (folder / f"{name}-key.pem").write_bytes(cert_gen.dump_private_key_as_pem(key))
    return folder / f"{name}.pem"


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("opcua-access")
    _credentials(path, "server", APPLICATION_URI, ExtendedKeyUsageOID.SERVER_AUTH)
    _credentials(path, "client", "urn:zerocal:test-client", ExtendedKeyUsageOID.CLIENT_AUTH)
    return path


@pytest.fixture(scope="module")
def cell(folder: Path) -> Iterator[Cell]:
    url = f"sqlite:///{folder / 'store.db'}"
    with serving(
        url,
        anonymous="off",
        certificate=folder / "server.pem",
        private_key=folder / "server-key.pem",
    ) as served:
        robot_add(served.store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        served.thread.refresh()
        yield served


def _client(cell: Cell, folder: Path, user: str | None, password: str | None = None) -> Client:
    client = Client(cell.endpoint, timeout=10)
    if user is not None:
        client.set_user(user)
        client.set_password(cell.secrets.get(user, "") if password is None else password)
    return client


async def _secure(client: Client, folder: Path) -> Client:
    await client.set_security(
        SecurityPolicyBasic256Sha256,
        certificate=str(folder / "client.pem"),
        private_key=str(folder / "client-key.pem"),
    )
    return client


def test_only_signed_and_encrypted_endpoints_without_anonymous_are_offered(cell, folder):
    async def main() -> list[ua.EndpointDescription]:
        client = Client(cell.endpoint, timeout=10)
        return await client.connect_and_get_server_endpoints()

    endpoints = run(main())
    assert {e.SecurityMode for e in endpoints} == {ua.MessageSecurityMode.SignAndEncrypt}
    assert {e.SecurityPolicyUri.rsplit("#", 1)[1] for e in endpoints} == {
        "Basic256Sha256",
        "Aes256_Sha256_RsaPss",
    }
    tokens = {t.TokenType for e in endpoints for t in e.UserIdentityTokens}
    assert tokens == {ua.UserTokenType.UserName}


def test_anonymous_a_wrong_password_and_an_unknown_user_are_refused(cell, folder):
    async def attempt(user: str | None, password: str | None) -> None:
        client = await _secure(_client(cell, folder, user, password), folder)
        async with client:
            await client.nodes.objects.read_browse_name()

    for user, password in ((None, None), ("rita", "zc_wrong"), ("nobody", "zc_x")):
        with pytest.raises(ua.UaStatusCodeError) as refused:
            run(attempt(user, password))
        assert type(refused.value).__name__ in (
            "BadIdentityTokenRejected",
            "BadUserAccessDenied",
        ), user
    # ... and a user with a live token gets in and reads.
    run(attempt("rita", None))


def test_a_token_revoked_during_a_session_stops_its_writes_at_once(cell, folder):
    async def main() -> tuple[ua.CallMethodResult, ua.CallMethodResult]:
        client = await _secure(_client(cell, folder, "ana"), folder)
        async with client:
            with cell.store.sessions.begin() as session:
                revoke(session, "carl", clock=cell.clock)  # another user's: ana still works
            allowed = await call(client, "cell1", "ForceCalibration", "encrypted and signed")
            with cell.store.sessions.begin() as session:
                revoke(session, "ana", clock=cell.clock)
            return allowed, await call(client, "cell1", "ReportEvent", "collision")

    allowed, after = run(main())
    assert allowed.StatusCode.is_good()
    assert ua.StatusCode(after.StatusCode.value).name == "BadUserAccessDenied"
    with cell.store.sessions() as session:
        robot_id = registry.robot_row(session, "cell1").id
        runs = session.query(Run).filter(Run.robot_id == robot_id).all()
    assert [(r.kind, r.requester) for r in runs] == [("calibration", "ana")]


def test_no_one_writes_a_variable(cell, folder):
    async def main() -> float | None:
        client = await _secure(_client(cell, folder, "rita"), folder)
        async with client:
            idx, node = await robot_node(client, "cell1")
            threshold = await node.get_child(f"{idx}:ThresholdMm")
            with pytest.raises(ua.uaerrors.BadUserAccessDenied):
                await threshold.write_value(ua.Variant(99.0, ua.VariantType.Double))
            return await threshold.read_value()

    assert run(main()) == 0.5


def test_bad_credentials_and_a_taken_port_fail_the_start_naming_the_cause(cell, folder):
    def start(**options: Any) -> None:
        server = OpcuaServer(cell.store, cell.config, monitor=cell.monitor, **options)
        OpcuaThread(server).start().stop()  # stops it if it did start: the test fails below

    missing = folder / "missing.pem"
    with pytest.raises(InputError, match=r"missing\.pem: cannot read: No such file"):
        start(port=0, certificate=missing, private_key=folder / "server-key.pem")
    not_a_certificate = folder / "store.db"
    with pytest.raises(InputError, match=r"store\.db: not an X\.509 certificate"):
        start(port=0, certificate=not_a_certificate, private_key=folder / "server-key.pem")
    with pytest.raises(ValueError, match="a certificate needs its private key"):
        start(port=0, certificate=folder / "server.pem")
    with pytest.raises(ValueError, match="anonymous must be one of"):
        start(port=0, anonymous="write")
    with pytest.raises(OSError, match="address already in use"):
        start(port=cell.thread.server.port)


def test_a_client_without_security_finds_no_endpoint_to_use(cell):
    async def main() -> None:
        async with connected(cell.endpoint, "rita", cell.secrets["rita"]):
            pass

    with pytest.raises(ua.UaError):  # the None policy is not served once a certificate is
        run(main())
