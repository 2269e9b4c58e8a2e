"""Which client applications may open a session: the trust list of the OPC UA server.

With ``[opcua] trusted_certificates = "DIR"`` the server checks each
client's application instance certificate when it creates a session (OPC
10000-4 5.6.2; asyncua calls the validator there, not at the secure
channel's opening): the certificate must be within its validity period,
carry the client's ApplicationUri in its subjectAltName, allow digital
signature, non-repudiation, key and data encipherment, be in ``DIR`` or be
issued by a CA certificate in ``DIR``, and not be revoked by a CRL in
``DIR/crl/``. asyncua's :class:`~asyncua.crypto.validator.CertificateValidator`
over its :class:`~asyncua.crypto.truststore.TrustStore` does the checking
(the chain through :mod:`cryptography`'s verifier); this module checks the
folder at startup, so that a typo or a stray file is an error naming it
and not a client refused later for no visible reason, and logs each
refused client. asyncua checks the certificate the client names in
CreateSession, not the one its secure channel was opened with; the user
manager checks that one again at ActivateSession
(:meth:`TrustListValidator.check_channel`) for the logins by user name and
the anonymous ones. An X509 user login hands the user manager the user's
certificate in place of the channel's, so there the application's trust
rests on what CreateSession named (the user has proven their own key).

The folder's rules follow what asyncua's TrustStore reads: the format comes
from the name (``.pem`` is PEM, ``.der`` DER), so every file directly in
``DIR`` must be a certificate with one of those two endings; the only
subfolder allowed is ``crl/``, whose files are CRLs of the same endings.
The TrustStore matches a revoked certificate by serial number alone (it
checks neither the CRL's issuer nor its signature): a CRL is as trusted as
the folder it lies in.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from asyncua import ua
from asyncua.common.utils import ServiceError
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from cryptography import x509
from cryptography.hazmat.primitives import serialization

log = logging.getLogger("zerocal.opcua")
CRL_FOLDER = "crl"
SUFFIXES = (".pem", ".der")
# asyncua's TRUSTED_VALIDATION without EXT_KEY_USAGE: an extended key usage
# of clientAuth is not asked for (OPC 10000-6 6.2.2 lists it, but many
# clients' certificates lack it, and the trust list is what decides).
CHECKS = (
    CertificateValidatorOptions.TIME_RANGE
    | CertificateValidatorOptions.URI
    | CertificateValidatorOptions.KEY_USAGE
    | CertificateValidatorOptions.TRUSTED
    | CertificateValidatorOptions.REVOKED
    | CertificateValidatorOptions.PEER_CLIENT
)


@dataclass(frozen=True, kw_only=True)
class TrustFolder:
    """A checked trust folder: its certificates and its CRLs (the files, by name)."""

    folder: Path
    certificates: tuple[Path, ...]
    crls: tuple[Path, ...]

    @property
    def crl_folder(self) -> Path | None:
        """Return the folder of the CRLs (None without one)."""
        crl = self.folder / CRL_FOLDER
        return crl if crl.is_dir() else None


class TrustFolderError(ValueError):
    """A trust folder that the server cannot use; ``path`` names the file or folder at fault."""

    def __init__(self, path: Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path, self.problem = path, problem


def scan_trust_folder(folder: Path) -> TrustFolder:
    """Return the certificates and CRLs of ``folder``, each loaded once; TrustFolderError if not.

    Refused: a missing folder, a folder without a certificate, a file that
    is not a certificate (or in ``crl/``, not a CRL) in the format its name
    says, any other subfolder.
    """
    if not folder.is_dir():
        raise TrustFolderError(folder, "no such folder")
    certificates: list[Path] = []
    crls: list[Path] = []
    for entry in sorted(folder.iterdir()):
        if entry.is_dir():
            if entry.name != CRL_FOLDER:
                raise TrustFolderError(entry, f"a subfolder other than {CRL_FOLDER}/ (for CRLs)")
            crls.extend(_load_all(entry, _load_crl, "CRL"))
        else:
            certificates.extend(_check_file(entry, _load_certificate, "certificate"))
    if not certificates:
        raise TrustFolderError(folder, "no certificate in it (.pem or .der files)")
    return TrustFolder(folder=folder, certificates=tuple(certificates), crls=tuple(crls))


def _load_all(folder: Path, load: Callable[[bytes, bool], object], what: str) -> list[Path]:
    loaded: list[Path] = []
    for entry in sorted(folder.iterdir()):
        if entry.is_dir():
            raise TrustFolderError(entry, f"a subfolder inside {folder.name}/")
        loaded.extend(_check_file(entry, load, what))
    return loaded


def _check_file(path: Path, load: Callable[[bytes, bool], object], what: str) -> list[Path]:
    """Return ``[path]`` if it holds a ``what`` in the format its name says; TrustFolderError."""
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise TrustFolderError(
            path, f"not a {what} file: asyncua reads only names ending .pem (PEM) or .der (DER)"
        )
    try:
        content = path.read_bytes()
    except OSError as exc:
        raise TrustFolderError(path, f"cannot read: {exc.strerror}") from exc
    try:
        load(content, suffix == ".pem")
    except ValueError as exc:
        raise TrustFolderError(path, f"not a {what} in {suffix[1:].upper()}: {exc}") from exc
    return [path]


def _load_certificate(content: bytes, pem: bool) -> x509.Certificate:
    if pem:
        return x509.load_pem_x509_certificate(content)
    return x509.load_der_x509_certificate(content)


def _load_crl(content: bytes, pem: bool) -> x509.CertificateRevocationList:
    if pem:
        return x509.load_pem_x509_crl(content)
    return x509.load_der_x509_crl(content)


def read_certificate(path: Path) -> x509.Certificate:
    """Return the certificate in ``path`` (PEM or DER, told by its content); ValueError if not."""
    try:
        content = path.read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read: {exc.strerror}") from exc
    pem = content.lstrip().startswith(b"-----BEGIN")
    return _load_certificate(content, pem)


def thumbprint(certificate: x509.Certificate) -> str:
    """Return the certificate's SHA-1 thumbprint in hex (OPC UA's name for a certificate)."""
    der = certificate.public_bytes(serialization.Encoding.DER)
    return hashlib.sha1(der, usedforsecurity=False).hexdigest()


async def trust_list_validator(trust: TrustFolder) -> TrustListValidator:
    """Return the validator of the clients' certificates over ``trust`` (its files read now)."""
    crl_folder = trust.crl_folder
    store = TrustStore([trust.folder], [] if crl_folder is None else [crl_folder])
    await store.load()
    return TrustListValidator(CertificateValidator(CHECKS, store), store, trust.folder)


class TrustListValidator:
    """asyncua's certificate validator that logs the client it refuses, then refuses it.

    asyncua validates the certificate the client names in CreateSession,
    and skips the check when it names none; it does not compare that
    certificate with the one the secure channel was opened with
    (internal_session.py, ``create_session``). :meth:`check_channel` checks
    the channel's own certificate, at ActivateSession (the user manager
    calls it), so a client cannot pass with another application's
    certificate, which is public, or with none.
    """

    def __init__(self, validator: CertificateValidator, store: TrustStore, folder: Path) -> None:
        self.validator, self.store, self.folder = validator, store, folder

    def check_channel(self, der: bytes | None) -> str | None:
        """Return why the secure channel's certificate ``der`` is refused (None: it passes).

        Checked: validity period, trusted (directly or by a CA), not revoked;
        the URI and key usage were checked on the certificate of CreateSession.
        """
        if not der:
            return "no certificate on the secure channel"
        try:
            certificate = x509.load_der_x509_certificate(der)
        except ValueError as exc:
            return f"the secure channel's certificate does not parse: {exc}"
        now = datetime.now(UTC)  # wall time, as asyncua's validator uses
        if not certificate.not_valid_before_utc <= now <= certificate.not_valid_after_utc:
            problem = "the secure channel's certificate is outside its validity"
        elif not self.store.is_trusted(certificate):
            problem = "the secure channel's certificate is not on the trust list"
        elif self.store.is_revoked(certificate):
            problem = "the secure channel's certificate is revoked"
        else:
            return None
        self._log_refusal(certificate, None, problem)
        return problem

    async def __call__(
        self, certificate: x509.Certificate, application: ua.ApplicationDescription
    ) -> None:
        """Return if ``certificate`` passes; raise asyncua's ServiceError (its Bad status)."""
        try:
            await self.validator.validate(certificate, application)
        except ServiceError as exc:
            self._log_refusal(certificate, application, ua.StatusCode(ua.UInt32(exc.code)).name)
            raise

    def _log_refusal(
        self,
        certificate: x509.Certificate,
        application: ua.ApplicationDescription | None,
        status: str,
    ) -> None:
        log.warning(
            "OPC UA client refused: its certificate does not pass the trust list",
            extra={
                "event": "opcua_client_refused",
                "subject": certificate.subject.rfc4514_string(),
                "thumbprint": thumbprint(certificate),
                "application_uri": None if application is None else application.ApplicationUri,
                "status": status,
                "trust_list": str(self.folder),
            },
        )
