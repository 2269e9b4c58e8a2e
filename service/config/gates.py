"""The settings of a calibration's acceptance gates, as a robot's thresholds give them.

The gates themselves (what each checks, the order, the outcome) are
:mod:`service.runs.gates`'.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from calibration.errors import InputError

# Beyond half a turn an offset change is not an angle error of any kind (and
# angles wrap); the bound means nothing there.
MAX_JUMP_BOUND_RAD = math.pi
MAX_TCP_ERROR_BOUND_M = 0.1  # a bound beyond 10 cm is a unit slip (mm for m)


@dataclass(frozen=True, kw_only=True)
class GateConfig:
    """The gates' bounds, as the robot's thresholds give them (``"gates"``), with defaults.

    Attributes
    ----------
    held_out_every : int
        Every k-th contact of a run (by its index in the run, the k-th, 2k-th,
        ...) is held out of the fit to test the candidate on; k >= 2. The
        default 5 keeps 80% of the contacts for the fit and gives 8 held-out
        contacts in a 40-contact run.
    held_out_margin : float
        How far the candidate must predict the held-out contacts better than
        the active version, in standard deviations of the statistic T (the
        module docstring); >= 0. The default 3 lets a candidate that is no
        better pass once in 740.
    max_jump_rad : float
        Largest change of an identified offset from the active version [rad],
        per joint; in (0, pi]. The default 0.02 rad (1.1 deg) is twice the
        largest mastering error a recalibration corrects (0.001-0.01 rad,
        ``calibration.identify.verdict.MAX_OFFSET_STD_RAD``) and a few mm at the TCP:
        more is a crash, a swapped motor or a plate out of place, for an
        operator to look at.
    max_tcp_error_m : float
        The largest predicted TCP error RMS over the working volume a
        candidate may have [m], in (0, 0.1]: the verdict gate refuses a model
        whose contacts do not cover the workspace that well. The default 0.5 mm
        is the service's default accuracy threshold.
    """

    held_out_every: int = 5
    held_out_margin: float = 3.0
    max_jump_rad: float = 0.02
    max_tcp_error_m: float = 5e-4

    def __post_init__(self) -> None:
        for name in ("held_out_every", "held_out_margin", "max_jump_rad", "max_tcp_error_m"):
            object.__setattr__(self, name, checked_setting(name, getattr(self, name)))

    @classmethod
    def from_thresholds(cls, thresholds: Mapping[str, Any]) -> GateConfig:
        """Return the gate settings of a robot's thresholds JSON, defaults for those absent.

        The settings are the keys of ``thresholds["gates"]``; the other keys of
        ``thresholds`` belong to other parts of the service and are not read.

        Raises
        ------
        InputError
            Naming the key: ``thresholds`` or ``gates`` not an object, an
            unknown setting, a wrong type or a value out of range.
        """
        if not isinstance(thresholds, Mapping):
            raise InputError("thresholds", f"must be an object, got {type(thresholds).__name__}")
        gates = thresholds.get("gates", {})
        if not isinstance(gates, Mapping):
            raise InputError("gates", f"must be an object, got {type(gates).__name__}")
        known = tuple(f.name for f in fields(cls))
        for key in gates:
            if key not in known:
                raise InputError(
                    f"gates.{key}", f"is not a gate setting (known: {', '.join(known)})"
                )
        return cls(**{str(key): value for key, value in gates.items()})

    def to_json(self) -> dict[str, Any]:
        """Return the settings as the ``"gates"`` object of the thresholds JSON."""
        return asdict(self)


def checked_setting(name: str, value: object) -> int | float:
    """Return a gate setting checked for type and range, or raise InputError naming it."""
    source = f"gates.{name}"
    if name == "held_out_every":
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise InputError(source, f"must be an integer, got {value!r}")
        if value < 2:
            raise InputError(source, f"is {value}: must be at least 2 (1 holds out every contact)")
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(source, f"must be a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise InputError(source, f"is {number}: must be finite")
    if name == "held_out_margin" and number < 0:
        raise InputError(source, f"is {number:g}: must be >= 0 (standard deviations)")
    if name == "max_jump_rad" and not 0 < number <= MAX_JUMP_BOUND_RAD:
        raise InputError(source, f"is {number:g} rad: must be in (0, pi]")
    if name == "max_tcp_error_m" and not 0 < number <= MAX_TCP_ERROR_BOUND_M:
        raise InputError(source, f"is {number:g} m: must be in (0, {MAX_TCP_ERROR_BOUND_M:g}]")
    return number
