"""The certificate files the config names: the OPC UA trust folder, scanned once, and a certificate.

``[opcua] trusted_certificates = "DIR"`` names a folder that asyncua's TrustStore
reads: the format comes from the name (``.pem`` is PEM, ``.der`` DER), so every
file directly in ``DIR`` must be a certificate with one of those two endings;
the only subfolder allowed is ``crl/``, whose files are CRLs of the same endings.
The config checks the folder when it is loaded (:func:`scan_trust_folder`), so a
typo or a stray file is an error naming it, not a client refused later for no
visible reason. The server's validator is :mod:`service.opcua.trust`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import serialization

CRL_FOLDER = "crl"
SUFFIXES = (".pem", ".der")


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
