"""What a check and a calibration return: the records the CLI prints and the API will send."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration.identify.result import CalibrationResult
from service.runs.gates import GateReport
from service.runs.monitor import MonitorUpdate
from service.store.models import RunState
from service.store.registry import VersionRecord


@dataclass(frozen=True, kw_only=True)
class CheckOutcome:
    """A check run: each contact's distance from its plate under the active version [m]."""

    robot: str
    run: int
    version: int
    residuals_m: np.ndarray  # (n_contacts,)
    cell_time_s: float
    failed_poses: int
    accuracy: MonitorUpdate | None = None  # the drift monitor's estimate after the check

    @property
    def rms_m(self) -> float:
        """RMS of the residuals [m] (NaN without contacts)."""
        r = self.residuals_m
        return float(np.sqrt(np.mean(r**2))) if len(r) else float("nan")

    def to_json(self) -> dict[str, object]:
        """Return the check as a JSON object."""
        return {
            "robot": self.robot,
            "run": self.run,
            "version": self.version,
            "contacts": len(self.residuals_m),
            "failed_poses": self.failed_poses,
            "residuals_m": self.residuals_m.tolist(),
            "residual_rms_m": self.rms_m if len(self.residuals_m) else None,
            "cell_time_s": self.cell_time_s,
            "accuracy": None if self.accuracy is None else self.accuracy.to_json(),
        }


@dataclass(frozen=True, kw_only=True)
class CalibrationOutcome:
    """A calibration run: the candidate it stored, the gates, and what became of it."""

    robot: str
    run: int
    state: RunState
    reason: str
    candidate: VersionRecord
    gates: GateReport
    result: CalibrationResult
    contacts: int
    held_out: int
    cell_time_s: float
    accuracy: MonitorUpdate | None = None  # the drift monitor's estimate after the run

    @property
    def activated(self) -> bool:
        """Return whether the candidate is now the active version."""
        return self.gates.outcome == "activate"

    def to_json(self) -> dict[str, object]:
        """Return the run, the candidate's number and state, the gates and the solve."""
        return {
            "robot": self.robot,
            "run": self.run,
            "state": self.state.value,
            "reason": self.reason,
            "version": self.candidate.version,
            "version_state": self.candidate.state.value,
            "activated": self.activated,
            "hash": self.candidate.hash,
            "gates": self.gates.to_json(),
            "contacts": self.contacts,
            "held_out": self.held_out,
            "cell_time_s": self.cell_time_s,
            "solve": self.result.to_json(),
            "accuracy": None if self.accuracy is None else self.accuracy.to_json(),
        }
