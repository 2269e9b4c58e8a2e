"""The service's config file (``zerocal serve --config zerocal.toml``), checked naming file and key.

```toml
[store]
url = "sqlite:///zerocal.db"   # else ZEROCAL_DATABASE_URL, else zerocal.db here

[service]
tick_s = 60         # how often the scheduler decides [s]
lease_s = 30        # the robot leases (run lock, fleet ownership) [s]
log_level = "info"  # debug, info, warning, error

[robots.cell1]
threshold_mm = 0.5  # the TCP error over the working volume the cell tolerates [mm]
risk = 0.05         # the probability of being over it the service accepts
horizon_h = 24      # how far ahead the crossing is predicted [h]
[robots.cell1.gates]  # optional: overrides the robot's stored gate settings
max_jump_rad = 0.02
```

Defaults (:data:`DEFAULT_THRESHOLD_MM` and the others) are documented in the
README with their sources. A robot in the store but not in the file takes
the defaults.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from calibration.errors import InputError
from service.gates import GateConfig

# 0.5 mm: a quarter of a typical 2 mm assembly tolerance, and 20x the UR5's
# 0.025 mm repeatability (the best a calibration can reach).
DEFAULT_THRESHOLD_MM = 0.5
DEFAULT_RISK = 0.05
DEFAULT_HORIZON_H = 24.0
LOG_LEVELS = ("debug", "info", "warning", "error")


class ServiceConfigError(InputError):
    """The service config file is invalid (the file and the key are named)."""


@dataclass(frozen=True)
class RobotPolicy:
    """What the service holds a robot to: threshold, accepted risk, prediction horizon."""

    threshold_m: float = DEFAULT_THRESHOLD_MM * 1e-3
    risk: float = DEFAULT_RISK
    horizon_s: float = DEFAULT_HORIZON_H * 3600.0
    gates: GateConfig | None = None  # None: the robot's stored gate settings


@dataclass(frozen=True)
class ServiceConfig:
    """The parsed config file; ``store`` is its ``[store]`` table for the URL resolution."""

    store: Mapping[str, Any] = field(default_factory=dict)
    tick_s: float = 60.0
    lease_s: float = 30.0
    log_level: str = "info"
    robots: Mapping[str, RobotPolicy] = field(default_factory=dict)

    def policy(self, robot: str) -> RobotPolicy:
        """Return ``robot``'s policy (the defaults when the file does not name it)."""
        return self.robots.get(robot, RobotPolicy())

    @classmethod
    def load(cls, path: Path | None) -> ServiceConfig:
        """Return the config in ``path`` (the defaults for None)."""
        if path is None:
            return cls()
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8-sig"))
        except OSError as exc:
            raise ServiceConfigError(path, f"cannot read: {exc.strerror}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ServiceConfigError(path, f"not valid TOML: {exc}") from exc
        return cls.from_dict(doc, str(path))

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str) -> ServiceConfig:
        """Return the config of a parsed document; ServiceConfigError naming the key."""
        _known(doc, {"store", "service", "robots"}, source, "")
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
        )


def _policy(table: Any, source: str, where: str) -> RobotPolicy:
    if not isinstance(table, Mapping):
        raise ServiceConfigError(source, f"{where} must be a table")
    _known(table, {"threshold_mm", "risk", "horizon_h", "gates"}, source, f"{where}.")
    gates = None
    if "gates" in table:
        try:
            gates = GateConfig.from_thresholds({"gates": table["gates"]})
        except InputError as exc:
            raise ServiceConfigError(source, f"{where}.{exc.source}: {exc.problem}") from exc
    prefix = f"{where}."
    return RobotPolicy(
        threshold_m=_number(
            table, "threshold_mm", DEFAULT_THRESHOLD_MM, (1e-3, 100.0), source, prefix
        )
        * 1e-3,
        risk=_number(table, "risk", DEFAULT_RISK, (1e-6, 0.5), source, prefix),
        horizon_s=_number(table, "horizon_h", DEFAULT_HORIZON_H, (0.1, 24.0 * 30), source, prefix)
        * 3600.0,
        gates=gates,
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
