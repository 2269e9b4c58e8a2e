"""The trust list's and the X509 users' config keys: parsed, resolved, refused naming the key.

No server here: the files are made in a temporary folder beside a config
file, and :meth:`ServiceConfig.load` reads it, as ``zerocal serve`` does
before it starts anything.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from service.cli.main import run
from service.config.settings import ServiceConfig, ServiceConfigError
from service.opcua.server import APPLICATION_URI
from tests.support.certs import issue, revocation_list

SERVER = 'certificate = "server.pem"\nprivate_key = "server-key.pem"\n'


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return a folder of certificates: the server's, a client's, a CA with its CRL."""
    folder = tmp_path_factory.mktemp("made")
    issue(folder, "server", APPLICATION_URI, usage=ExtendedKeyUsageOID.SERVER_AUTH)
    issue(folder, "client", "urn:test:client")
    ca = issue(folder, "ca", "", ca=True)
    crl = revocation_list(ca, [])
    (folder / "ca-crl.der").write_bytes(crl.public_bytes(serialization.Encoding.DER))
    return folder


@pytest.fixture
def config_dir(made: Path, tmp_path: Path) -> Path:
    """Return a config folder with the server's files and ``pki/trusted`` holding the client's."""
    for name in ("server.pem", "server-key.pem"):
        shutil.copy(made / name, tmp_path)
    trusted = tmp_path / "pki" / "trusted"
    trusted.mkdir(parents=True)
    shutil.copy(made / "client.pem", trusted)
    return tmp_path


def _load(config_dir: Path, text: str) -> ServiceConfig:
    path = config_dir / "zerocal.toml"
    path.write_text("[opcua]\n" + text, encoding="utf-8")
    return ServiceConfig.load(path)


def test_the_paths_of_the_opcua_table_start_at_the_config_files_folder(
    config_dir: Path, made: Path, monkeypatch: pytest.MonkeyPatch
):
    (config_dir / "pki" / "trusted" / "crl").mkdir()
    shutil.copy(made / "ca-crl.der", config_dir / "pki" / "trusted" / "crl")
    shutil.copy(made / "ca.pem", config_dir / "pki" / "trusted")
    shutil.copy(made / "client.pem", config_dir / "ana.pem")
    monkeypatch.chdir(made)  # not the config's folder: the paths must not start here
    text = SERVER + 'trusted_certificates = "pki/trusted"\n'
    text += '[opcua.certificate_users]\nana = "ana.pem"\n'
    opcua = _load(config_dir, text).opcua
    assert opcua.certificate == config_dir / "server.pem"
    assert opcua.trusted_certificates == config_dir / "pki" / "trusted"
    assert opcua.certificate_users == {"ana": config_dir / "ana.pem"}
    absolute = f'trusted_certificates = "{config_dir / "pki" / "trusted"}"\n'
    assert _load(config_dir, SERVER + absolute).opcua.trusted_certificates == (
        config_dir / "pki" / "trusted"
    )
    assert _load(config_dir, SERVER).opcua.trusted_certificates is None  # the default


@pytest.mark.parametrize(
    ("prepare", "text", "words"),
    [
        (None, 'trusted_certificates = "pki/trusted"\n', "needs opcua.certificate"),
        (None, SERVER + 'trusted_certificates = "pki/none"\n', "pki/none: no such folder"),
        (None, SERVER + "trusted_certificates = 3\n", "must be a folder path"),
        ("empty", SERVER + 'trusted_certificates = "pki/trusted"\n', "no certificate in it"),
        ("text", SERVER + 'trusted_certificates = "pki/trusted"\n', "notes.pem: not a certificate"),
        ("crt", SERVER + 'trusted_certificates = "pki/trusted"\n', "client.crt: not a certificate"),
        ("folder", SERVER + 'trusted_certificates = "pki/trusted"\n', "old: a subfolder other"),
        ("crl", SERVER + 'trusted_certificates = "pki/trusted"\n', "crl/client.pem: not a CRL"),
        (None, '[opcua.certificate_users]\nana = "server.pem"\n', "needs opcua.certificate"),
        (None, SERVER + '[opcua.certificate_users]\nana = "no.pem"\n', "users.ana: no file"),
        (
            None,
            SERVER + '[opcua.certificate_users]\nana = "server-key.pem"\n',
            "users.ana: {dir}/server-key.pem: not a certificate",
        ),
        (
            None,
            SERVER + '[opcua.certificate_users]\nana = "server.pem"\nbo = "server.pem"\n',
            "users.bo: {dir}/server.pem: the certificate of opcua.certificate_users.ana",
        ),
        (None, SERVER + "certificate_users = 1\n", "[opcua.certificate_users] must be a table"),
    ],
)
def test_a_bad_trust_list_or_user_certificate_is_refused_naming_the_key_and_the_path(
    config_dir: Path, prepare: str | None, text: str, words: str
):
    trusted = config_dir / "pki" / "trusted"
    if prepare == "empty":
        (trusted / "client.pem").unlink()
    elif prepare == "text":
        (trusted / "notes.pem").write_text("see the wiki", encoding="utf-8")
    elif prepare == "crt":
        (trusted / "client.pem").rename(trusted / "client.crt")
    elif prepare == "folder":
        (trusted / "old").mkdir()
    elif prepare == "crl":  # a certificate where a CRL belongs
        (trusted / "crl").mkdir()
        shutil.copy(trusted / "client.pem", trusted / "crl")
    with pytest.raises(ServiceConfigError) as caught:
        _load(config_dir, text)
    message = str(caught.value)
    assert str(config_dir / "zerocal.toml") in message
    assert words.format(dir=config_dir) in message
    key = "opcua.certificate_users" if "certificate_users" in text else "opcua.trusted_certificates"
    assert key in message


def test_zerocal_serve_exits_with_the_config_errors_code_naming_the_folder(
    config_dir: Path, capsys: pytest.CaptureFixture[str]
):
    path = config_dir / "zerocal.toml"
    path.write_text(f'[opcua]\n{SERVER}trusted_certificates = "pki/none"\n', encoding="utf-8")
    assert run(["serve", "--config", str(path)]) == 2  # as every bad config file
    err = capsys.readouterr().err
    assert "opcua.trusted_certificates" in err and str(config_dir / "pki" / "none") in err
