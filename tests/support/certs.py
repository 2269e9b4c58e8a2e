"""Certificates for the OPC UA tests, made with cryptography: applications, CAs, CRLs.

Keys are RSA 2048 (asyncua's :func:`~asyncua.crypto.cert_gen.generate_private_key`,
about 0.1 s each), so a module makes its set once. The extensions are those
OPC 10000-6 6.2.2 asks of an application instance certificate and that
asyncua's validator checks: subjectAltName with the application URI, key
usage with digital signature, non-repudiation, key and data encipherment,
extended key usage client or server authentication.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

from asyncua.crypto import cert_gen
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import rsa
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID


@dataclass(frozen=True, kw_only=True)
class Credentials:
    """A certificate and its key, in memory and as PEM files."""

    certificate: x509.Certificate
    key: rsa.RSAPrivateKey
    uri: str  # the application URI in its subjectAltName ("" for a CA)
    certificate_file: Path
    key_file: Path

    @property
    def der(self) -> bytes:
        """Return the certificate's DER bytes."""
        return self.certificate.public_bytes(serialization.Encoding.DER)


def issue(
    folder: Path,
    name: str,
    uri: str,
    *,
    issuer: Credentials | None = None,
    valid: tuple[timedelta, timedelta] = (timedelta(hours=-1), timedelta(days=2)),
    ca: bool = False,
    usage: x509.ObjectIdentifier = ExtendedKeyUsageOID.CLIENT_AUTH,
) -> Credentials:
    """Write ``name``.pem and ``name``-key.pem; return them.

    ``issuer`` None: self-signed (a CA by its basic constraints, as asyncua's
    self-signed application certificates are, so the cryptography verifier
    takes it as its own anchor); else signed by ``issuer``. ``valid``: from
    and to, relative to now. ``ca``: a CA certificate (may sign, no URI use).
    """
    key = cert_gen.generate_private_key()
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
    now = datetime.now(UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject if issuer is None else issuer.certificate.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now + valid[0])
        .not_valid_after(now + valid[1])
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.BasicConstraints(ca=ca or issuer is None, path_length=None), critical=True
        )
    )
    if issuer is not None:
        builder = builder.add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(issuer.key.public_key()),
            critical=False,
        )
    if ca:
        builder = builder.add_extension(_key_usage(ca=True), critical=True)
    else:
        builder = (
            builder.add_extension(
                x509.SubjectAlternativeName(
                    [
                        x509.UniformResourceIdentifier(uri),
                        x509.DNSName("localhost"),
                        x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                    ]
                ),
                critical=False,
            )
            .add_extension(_key_usage(ca=False, self_signed=issuer is None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([usage]), critical=False)
        )
    signer = key if issuer is None else issuer.key
    certificate = builder.sign(signer, hashes.SHA256())
    return _write(folder, name, certificate, key, uri)


def revocation_list(
    issuer: Credentials, revoked: list[Credentials]
) -> x509.CertificateRevocationList:
    """Return a CRL of ``issuer`` revoking ``revoked``."""
    now = datetime.now(UTC)
    builder = (
        x509.CertificateRevocationListBuilder()
        .issuer_name(issuer.certificate.subject)
        .last_update(now - timedelta(hours=1))
        .next_update(now + timedelta(days=2))
    )
    for item in revoked:
        builder = builder.add_revoked_certificate(
            x509.RevokedCertificateBuilder()
            .serial_number(item.certificate.serial_number)
            .revocation_date(now - timedelta(minutes=5))
            .build()
        )
    return builder.sign(issuer.key, hashes.SHA256())


def _key_usage(*, ca: bool, self_signed: bool = False) -> x509.KeyUsage:
    return x509.KeyUsage(
        digital_signature=True,
        content_commitment=not ca,
        key_encipherment=not ca,
        data_encipherment=not ca,
        key_agreement=False,
        key_cert_sign=ca or self_signed,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _write(
    folder: Path, name: str, certificate: x509.Certificate, key: rsa.RSAPrivateKey, uri: str
) -> Credentials:
    certificate_file, key_file = folder / f"{name}.pem", folder / f"{name}-key.pem"
    certificate_file.write_bytes(certificate.public_bytes(serialization.Encoding.PEM))
    key_file.write_bytes(cert_gen.dump_private_key_as_pem(key))
    return Credentials(
        certificate=certificate,
        key=key,
        uri=uri,
        certificate_file=certificate_file,
        key_file=key_file,
    )
