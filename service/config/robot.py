"""A stored robot's operating settings: gates, run sizes, noise model, with documented defaults.

Kept in the robot's ``thresholds`` (JSON), given at ``zerocal robot add
--config FILE`` as TOML tables; anything absent takes its default:

========================  ==========  ================================================
key                       default     meaning
========================  ==========  ================================================
``check.contacts``        5           contacts of a check run
``calibration.contacts``  40          the most contacts a calibration plans
``calibration.budget_s``  600         cell time a calibration may take [s]
``calibration.model``     ``"auto"``  the model level to identify: ``offsets``, ``lengths``,
                                      ``geometric``, or ``auto`` (chosen by held-out contacts)
``noise.q_std_rad``       1.2e-5      joint reading noise [rad] (the solve's weights)
``noise.p_std_m``         5e-6        contact position noise [m]
``gates.*``               see         :class:`service.config.gates.GateConfig`
========================  ==========  ================================================

The noise defaults are the emulated cell's (encoder noise, a slow stiff
approach: ECOSYSTEM.md); a real arm should give its own. Unknown keys,
wrong types and implausible values are refused naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from calibration.design.design import MAX_CONTACTS
from calibration.errors import InputError
from calibration.identify.kinematic import MODEL_CHOICES
from calibration.identify.noise import NoiseModel
from service.config.gates import GateConfig

TABLES = ("check", "calibration", "noise", "gates")
# Typical lever of a joint offset on the probe position [m], for the check design's noise.
LEVER_M = 1.0


class ConfigError(InputError):
    """A robot's settings are invalid (the key and the problem are named)."""


@dataclass(frozen=True)
class RobotConfig:
    """Operating settings of one robot (see the module docstring for keys and defaults)."""

    check_contacts: int = 5
    calibration_contacts: int = 40
    calibration_budget_s: float = 600.0
    calibration_model: str = "auto"
    noise: NoiseModel = field(default_factory=lambda: NoiseModel(q_std=1.2e-5, p_std=5e-6))
    gates: GateConfig = field(default_factory=GateConfig)

    @property
    def contact_sigma_m(self) -> float:
        """Noise of one contact's distance from its plate [m] (check design)."""
        return math.hypot(self.noise.p_std, LEVER_M * self.noise.q_std)

    @classmethod
    def from_thresholds(
        cls, thresholds: Mapping[str, Any], source: str = "robot config"
    ) -> RobotConfig:
        """Return the settings from a robot's ``thresholds`` mapping; ConfigError naming the key."""
        if not isinstance(thresholds, Mapping):
            raise ConfigError(source, "must be a table of tables")
        unknown = sorted(set(thresholds) - set(TABLES))
        if unknown:
            raise ConfigError(source, f"unknown table {unknown[0]!r} (known: {', '.join(TABLES)})")
        check = _table(thresholds, "check", {"contacts"}, source)
        calibration = _table(thresholds, "calibration", {"contacts", "budget_s", "model"}, source)
        noise = _table(thresholds, "noise", {"q_std_rad", "p_std_m"}, source)
        defaults = cls()
        try:
            gates = GateConfig.from_thresholds(thresholds)
        except InputError as exc:  # name the file (or robot) as the other keys do
            raise ConfigError(f"{source}: {exc.source}", exc.problem) from exc
        return cls(
            check_contacts=_count(
                check, "contacts", defaults.check_contacts, f"{source}: check", 1
            ),
            calibration_contacts=_count(
                calibration, "contacts", defaults.calibration_contacts, f"{source}: calibration", 7
            ),
            calibration_budget_s=_positive(
                calibration, "budget_s", defaults.calibration_budget_s, f"{source}: calibration"
            ),
            calibration_model=_choice(
                calibration, "model", defaults.calibration_model, f"{source}: calibration"
            ),
            noise=NoiseModel(
                q_std=_positive(noise, "q_std_rad", defaults.noise.q_std, f"{source}: noise"),
                p_std=_positive(noise, "p_std_m", defaults.noise.p_std, f"{source}: noise"),
            ),
            gates=gates,
        )

    def to_json(self) -> dict[str, Any]:
        """Return every setting, defaults included, as the thresholds tables."""
        return {
            "check": {"contacts": self.check_contacts},
            "calibration": {
                "contacts": self.calibration_contacts,
                "budget_s": self.calibration_budget_s,
                "model": self.calibration_model,
            },
            "noise": {"q_std_rad": self.noise.q_std, "p_std_m": self.noise.p_std},
            "gates": self.gates.to_json(),
        }


def _choice(table: Mapping[str, Any], key: str, default: str, source: str) -> str:
    value = table.get(key, default)
    if value not in MODEL_CHOICES:
        raise ConfigError(
            f"{source}.{key}", f"is {value!r}: must be one of {', '.join(MODEL_CHOICES)}"
        )
    return str(value)


def _table(
    thresholds: Mapping[str, Any], name: str, keys: set[str], source: str
) -> Mapping[str, Any]:
    table = thresholds.get(name, {})
    if not isinstance(table, Mapping):
        raise ConfigError(f"{source}: {name}", "must be a table")
    unknown = sorted(set(table) - keys)
    if unknown:
        raise ConfigError(
            f"{source}: {name}", f"unknown key {unknown[0]!r} (known: {', '.join(sorted(keys))})"
        )
    return table


def _count(table: Mapping[str, Any], key: str, default: int, source: str, least: int) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{source}.{key}", f"must be a whole number, got {value!r}")
    if not least <= value <= MAX_CONTACTS:
        raise ConfigError(f"{source}.{key}", f"must be in [{least}, {MAX_CONTACTS}], got {value}")
    return value


def _positive(table: Mapping[str, Any], key: str, default: float, source: str) -> float:
    value = table.get(key, default)
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ConfigError(f"{source}.{key}", f"must be a positive finite number, got {value!r}")
    return float(value)
