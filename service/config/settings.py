"""The service's config file (``zerocal serve --config zerocal.toml``), checked naming file and key.

```toml
[store]
url = "sqlite:///zerocal.db"   # else ZEROCAL_DATABASE_URL, else zerocal.db here

[service]
tick_s = 60         # how often the scheduler decides [s]
lease_s = 30        # the robot leases (run lock, fleet ownership) [s]
log_level = "info"  # debug, info, warning, error

[api]
host = "127.0.0.1"  # the HTTP API (service/api); 0.0.0.0 to serve the cell network
port = 8470
tls_cert = "/etc/zerocal/cert.pem"  # optional: HTTPS with both files (PEM)
tls_key = "/etc/zerocal/key.pem"
max_body_kb = 1024  # a larger request body is refused (413)

[opcua]
enabled = true
host = "127.0.0.1"
port = 4840
anonymous = "read"  # "read": anonymous clients browse and read; "off": refused
certificate = "/etc/zerocal/opcua-cert.pem"  # optional: Basic256Sha256 sign and encrypt only
private_key = "/etc/zerocal/opcua-key.pem"
trusted_certificates = "pki/trusted"  # optional, with a certificate: the clients let in
refresh_s = 1.0     # how often the variables are read from the store [s]
[opcua.certificate_users]  # optional, with a certificate: X509 user logins, token name = file
ana = "pki/users/ana.der"

[robots.cell1]
threshold_mm = 0.5  # the TCP error over the working volume the cell tolerates [mm]
risk = 0.05         # the probability of being over it the service accepts
horizon_h = 24      # how far ahead the crossing is predicted [h]
knock_every_h = 40  # the knock rate's prior mean interval (monitors/knock_hazard.py) [h]
budget_percent = 2  # optional: share of job time its own runs may take (scheduling/budget.py) [%]
budget_cap_min = 10  # optional, with it: the most budget saved [min] (default: 8 h's worth)
budget_risk = 0.5   # optional, with it: a calibration is due over this when the bucket is empty
[robots.cell1.gates]  # optional: overrides the robot's stored gate settings
max_jump_rad = 0.02
```

The ``[api]`` and ``[opcua]`` tables' file paths, when relative, are taken
from the config file's folder, so a config and its certificates move
together (a document given as a dict, without a file: the working
directory).
Defaults (:data:`DEFAULT_THRESHOLD_MM` and the others, in
:mod:`service.config.defaults`) are documented in the README with their
sources. A robot in the store but not in the file takes the defaults.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives import serialization

from calibration.errors import InputError
from monitors.knock_hazard import KnockPrior
from service.config.certificates import TrustFolderError, read_certificate, scan_trust_folder
from service.config.defaults import (
    ANONYMOUS,
    DEFAULT_API_PORT,
    DEFAULT_BUDGET_RISK,
    DEFAULT_HORIZON_H,
    DEFAULT_KNOCK_EVERY_H,
    DEFAULT_OPCUA_PORT,
    DEFAULT_RISK,
    DEFAULT_THRESHOLD_MM,
    LOG_LEVELS,
)
from service.config.gates import GateConfig
from service.core.files import read_toml


class ServiceConfigError(InputError):
    """The service config file is invalid (the file and the key are named)."""


@dataclass(frozen=True)
class RobotPolicy:
    """What the service holds a robot to: threshold, accepted risk, prediction horizon."""

    threshold_m: float = DEFAULT_THRESHOLD_MM * 1e-3
    risk: float = DEFAULT_RISK
    horizon_s: float = DEFAULT_HORIZON_H * 3600.0
    gates: GateConfig | None = None  # None: the robot's stored gate settings
    knock_every_s: float = DEFAULT_KNOCK_EVERY_H * 3600.0  # the knock prior's mean interval
    budget_share: float | None = (
        None  # share of job time its own runs may take (service.scheduling.budget)
    )
    budget_cap_s: float | None = None  # the most budget saved [s] (None: 8 h of jobs' worth)
    budget_risk: float = DEFAULT_BUDGET_RISK  # due level with an empty bucket (scheduler.due_risk)

    @property
    def knock_prior(self) -> KnockPrior:
        """Return the prior of the robot's knock rate (exponential, of mean 1 / knock_every)."""
        return KnockPrior(alpha0=1.0, beta0_s=self.knock_every_s)


@dataclass(frozen=True)
class ApiConfig:
    """The HTTP API's listener: loopback unless configured, HTTPS with both TLS files."""

    enabled: bool = True
    host: str = "127.0.0.1"
    port: int = DEFAULT_API_PORT
    tls_cert: Path | None = None
    tls_key: Path | None = None
    max_body_bytes: int = 1024 * 1024


@dataclass(frozen=True)
class OpcuaConfig:
    """The OPC UA server's endpoint and what anonymous clients may do."""

    enabled: bool = True
    host: str = "127.0.0.1"
    port: int = DEFAULT_OPCUA_PORT
    anonymous: str = "read"
    certificate: Path | None = None  # with private_key: signed and encrypted endpoints only
    private_key: Path | None = None
    refresh_s: float = 1.0
    trusted_certificates: Path | None = None  # the trust list's folder (service.opcua.trust)
    certificate_users: Mapping[str, Path] = field(default_factory=dict)  # token name -> file

    @property
    def endpoint(self) -> str:
        """Return the server's endpoint URL."""
        return f"opc.tcp://{self.host}:{self.port}/zerocal/"


@dataclass(frozen=True)
class ServiceConfig:
    """The parsed config file; ``store`` is its ``[store]`` table for the URL resolution."""

    store: Mapping[str, Any] = field(default_factory=dict)
    tick_s: float = 60.0
    lease_s: float = 30.0
    log_level: str = "info"
    robots: Mapping[str, RobotPolicy] = field(default_factory=dict)
    api: ApiConfig = field(default_factory=ApiConfig)
    opcua: OpcuaConfig = field(default_factory=OpcuaConfig)

    def policy(self, robot: str) -> RobotPolicy:
        """Return ``robot``'s policy (the defaults when the file does not name it)."""
        return self.robots.get(robot, RobotPolicy())

    @classmethod
    def load(cls, path: Path | None) -> ServiceConfig:
        """Return the config in ``path`` (the defaults for None)."""
        if path is None:
            return cls()
        doc = read_toml(path, error=ServiceConfigError)
        return cls.from_dict(doc, str(path), folder=path.parent)

    @classmethod
    def from_dict(
        cls, doc: Mapping[str, Any], source: str, *, folder: Path | None = None
    ) -> ServiceConfig:
        """Return the config of a parsed document; ServiceConfigError naming the key.

        ``folder``: where the ``[api]`` and ``[opcua]`` tables' relative
        paths start (the file's folder; None: the working directory).
        """
        _known(doc, {"store", "service", "robots", "api", "opcua"}, source, "")
        store = _table(doc, "store", source)
        _known(store, {"url"}, source, "store.")
        service = _table(doc, "service", source)
        _known(service, {"tick_s", "lease_s", "log_level"}, source, "service.")
        level = service.get("log_level", "info")
        if level not in LOG_LEVELS:
            raise ServiceConfigError(source, f"service.log_level must be one of {LOG_LEVELS}")
        robots = {
            str(name): _policy(table, source, f"robots.{name}")
            for name, table in _table(doc, "robots", source).items()
        }
        return cls(
            store=dict(store),
            tick_s=_number(service, "tick_s", 60.0, (1.0, 3600.0), source, "service."),
            lease_s=_number(service, "lease_s", 30.0, (2.0, 3600.0), source, "service."),
            log_level=level,
            robots=robots,
            api=_api(_table(doc, "api", source), source, folder),
            opcua=_opcua(_table(doc, "opcua", source), source, folder or Path()),
        )


def _api(table: Mapping[str, Any], source: str, folder: Path | None) -> ApiConfig:
    keys = {"enabled", "host", "port", "tls_cert", "tls_key", "max_body_kb"}
    _known(table, keys, source, "api.")
    cert, key = (_path(table, k, source, "api.", folder) for k in ("tls_cert", "tls_key"))
    if (cert is None) != (key is None):
        raise ServiceConfigError(source, "api.tls_cert and api.tls_key go together: give both")
    return ApiConfig(
        enabled=_flag(table, "enabled", source, "api."),
        host=_host(table, source, "api."),
        port=_port(table, DEFAULT_API_PORT, source, "api.", low=0),  # 0: any free port
        tls_cert=cert,
        tls_key=key,
        max_body_bytes=int(_number(table, "max_body_kb", 1024, (1, 1024 * 64), source, "api."))
        * 1024,
    )


def _opcua(table: Mapping[str, Any], source: str, folder: Path) -> OpcuaConfig:
    keys = {"enabled", "host", "port", "anonymous", "certificate", "private_key", "refresh_s"}
    keys |= {"trusted_certificates", "certificate_users"}
    _known(table, keys, source, "opcua.")
    cert, key = (_path(table, k, source, "opcua.", folder) for k in ("certificate", "private_key"))
    if (cert is None) != (key is None):
        raise ServiceConfigError(
            source, "opcua.certificate and opcua.private_key go together: give both"
        )
    anonymous = table.get("anonymous", "read")
    if anonymous not in ANONYMOUS:
        raise ServiceConfigError(
            source, f"opcua.anonymous must be one of {ANONYMOUS}, got {anonymous!r}"
        )
    return OpcuaConfig(
        enabled=_flag(table, "enabled", source, "opcua."),
        host=_host(table, source, "opcua."),
        port=_port(table, DEFAULT_OPCUA_PORT, source, "opcua."),
        anonymous=anonymous,
        certificate=cert,
        private_key=key,
        refresh_s=_number(table, "refresh_s", 1.0, (0.1, 60.0), source, "opcua."),
        trusted_certificates=_trust_folder(table, source, folder, cert is not None),
        certificate_users=_certificate_users(table, source, folder, cert is not None),
    )


def _trust_folder(
    table: Mapping[str, Any], source: str, folder: Path, has_certificate: bool
) -> Path | None:
    value = table.get("trusted_certificates")
    if value is None:
        return None
    if not has_certificate:
        raise ServiceConfigError(
            source,
            "opcua.trusted_certificates needs opcua.certificate and opcua.private_key: "
            "without them only the None security policy is served, where clients send "
            "no certificate to check",
        )
    if not isinstance(value, str) or not value:
        raise ServiceConfigError(source, "opcua.trusted_certificates must be a folder path")
    path = folder / value
    try:
        scan_trust_folder(path)
    except TrustFolderError as exc:
        raise ServiceConfigError(
            source, f"opcua.trusted_certificates: {exc.path}: {exc.problem}"
        ) from exc
    return path


def _certificate_users(
    table: Mapping[str, Any], source: str, folder: Path, has_certificate: bool
) -> dict[str, Path]:
    users = table.get("certificate_users", {})
    if not isinstance(users, Mapping):
        raise ServiceConfigError(source, "[opcua.certificate_users] must be a table")
    if users and not has_certificate:
        raise ServiceConfigError(
            source,
            "opcua.certificate_users needs opcua.certificate and opcua.private_key: "
            "an X509 user token is signed with a policy the None endpoint does not have",
        )
    out: dict[str, Path] = {}
    seen: dict[bytes, str] = {}
    for name in users:
        path = _path(users, name, source, "opcua.certificate_users.", folder)
        assert path is not None  # the key is there
        try:
            der = read_certificate(path).public_bytes(serialization.Encoding.DER)
        except ValueError as exc:
            raise ServiceConfigError(
                source, f"opcua.certificate_users.{name}: {path}: not a certificate: {exc}"
            ) from exc
        if der in seen:
            raise ServiceConfigError(
                source,
                f"opcua.certificate_users.{name}: {path}: the certificate of "
                f"opcua.certificate_users.{seen[der]} already (one certificate, one user)",
            )
        seen[der] = str(name)
        out[str(name)] = path
    return out


def _flag(table: Mapping[str, Any], key: str, source: str, prefix: str) -> bool:
    value = table.get(key, True)
    if not isinstance(value, bool):
        raise ServiceConfigError(source, f"{prefix}{key} must be true or false, got {value!r}")
    return value


def _host(table: Mapping[str, Any], source: str, prefix: str) -> str:
    value = table.get("host", "127.0.0.1")
    if not isinstance(value, str) or not value.strip() or any(c.isspace() for c in value):
        raise ServiceConfigError(source, f"{prefix}host must be a host name or address")
    return value


def _port(table: Mapping[str, Any], default: int, source: str, prefix: str, low: int = 1) -> int:
    value = table.get("port", default)
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= 65535:
        raise ServiceConfigError(source, f"{prefix}port must be an integer in [{low}, 65535]")
    return value


def _path(
    table: Mapping[str, Any], key: str, source: str, prefix: str, folder: Path | None = None
) -> Path | None:
    """Return the file path at ``key`` (relative: from ``folder``, None the working directory)."""
    value = table.get(key)
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise ServiceConfigError(source, f"{prefix}{key} must be a file path")
    path = Path(value) if folder is None else folder / value
    if not path.is_file():
        shown = repr(value) if str(path) == value else f"{value!r} ({path})"
        raise ServiceConfigError(source, f"{prefix}{key}: no file {shown}")
    return path


def _policy(table: Any, source: str, where: str) -> RobotPolicy:
    if not isinstance(table, Mapping):
        raise ServiceConfigError(source, f"{where} must be a table")
    keys = {
        "threshold_mm",
        "risk",
        "horizon_h",
        "gates",
        "knock_every_h",
        "budget_percent",
        "budget_cap_min",
        "budget_risk",
    }
    _known(table, keys, source, f"{where}.")
    gates = None
    if "gates" in table:
        try:
            gates = GateConfig.from_thresholds({"gates": table["gates"]})
        except InputError as exc:
            raise ServiceConfigError(source, f"{where}.{exc.source}: {exc.problem}") from exc
    prefix = f"{where}."
    share = cap_s = None
    if "budget_percent" in table:
        share = _number(table, "budget_percent", 0.0, (0.01, 100.0), source, prefix) / 100.0
    if "budget_cap_min" in table:
        if share is None:
            raise ServiceConfigError(source, f"{prefix}budget_cap_min needs budget_percent")
        cap_s = 60.0 * _number(table, "budget_cap_min", 0.0, (0.5, 7 * 24.0 * 60), source, prefix)
    risk = _number(table, "risk", DEFAULT_RISK, (1e-6, 0.5), source, prefix)
    budget_risk = DEFAULT_BUDGET_RISK
    if "budget_risk" in table:
        if share is None:
            raise ServiceConfigError(source, f"{prefix}budget_risk needs budget_percent")
        budget_risk = _number(table, "budget_risk", 0.0, (1e-6, 0.99), source, prefix)
        if budget_risk < risk:
            raise ServiceConfigError(
                source,
                f"{prefix}budget_risk ({budget_risk:g}) must not be below the risk ({risk:g})",
            )
    return RobotPolicy(
        threshold_m=_number(
            table, "threshold_mm", DEFAULT_THRESHOLD_MM, (1e-3, 100.0), source, prefix
        )
        * 1e-3,
        risk=risk,
        horizon_s=_number(table, "horizon_h", DEFAULT_HORIZON_H, (0.1, 24.0 * 30), source, prefix)
        * 3600.0,
        gates=gates,
        knock_every_s=_number(
            table, "knock_every_h", DEFAULT_KNOCK_EVERY_H, (0.1, 24.0 * 3650), source, prefix
        )
        * 3600.0,
        budget_share=share,
        budget_cap_s=cap_s,
        budget_risk=budget_risk,
    )


def _table(doc: Mapping[str, Any], name: str, source: str) -> Mapping[str, Any]:
    value = doc.get(name, {})
    if not isinstance(value, Mapping):
        raise ServiceConfigError(source, f"[{name}] must be a table")
    return value


def _known(table: Mapping[str, Any], keys: set[str], source: str, prefix: str) -> None:
    unknown = sorted(set(table) - keys)
    if unknown:
        known = ", ".join(sorted(keys))
        raise ServiceConfigError(source, f"unknown key {prefix}{unknown[0]} (known: {known})")


def _number(
    table: Mapping[str, Any],
    key: str,
    default: float,
    bounds: tuple[float, float],
    source: str,
    prefix: str,
) -> float:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ServiceConfigError(source, f"{prefix}{key} must be a number, got {value!r}")
    low, high = bounds
    if not low <= value <= high:
        raise ServiceConfigError(
            source, f"{prefix}{key} must be in [{low:g}, {high:g}], got {value!r}"
        )
    return float(value)
