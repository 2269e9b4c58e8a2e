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
and not a client refused later for no visible reason (the config does
that, :mod:`service.config.certificates`), and logs each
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

import logging
from datetime import UTC, datetime
from pathlib import Path

from asyncua import ua
from asyncua.common.utils import ServiceError
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from cryptography import x509

from service.config.certificates import TrustFolder, thumbprint

log = logging.getLogger("zerocal.opcua")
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
