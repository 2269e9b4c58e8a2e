"""The acceptance gates of a calibration candidate: whether it may replace the active.

Four gates, in this order, each evaluated even after one failed (so that every
reason is stored): ``verdict``, the solve's verdict is ok; ``held_out``, the
contacts held out of the fit (every k-th of the run, :func:`held_out_mask`) are
predicted better by the candidate than by the active version, beyond their
noise; ``identified``, every offset expected to be identifiable is; ``jump``,
no identified offset moved from the active version by more than a bound (more
is a crash, a swapped motor or a bad plate, not drift). The first failing gate
decides: ``reject`` for the first three, ``park`` (for an operator) for the
jump; all passing is ``activate``.

The held-out statistic T and the active version's fitted planes are
:mod:`service.runs.validation`'s (derived in its docstring).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

import numpy as np

from calibration.errors import InputError
from calibration.identify.noise import NoiseModel
from calibration.identify.problem import N_OFFSETS
from calibration.identify.result import CalibrationResult
from calibration.identify.verdict import CHI2_LEVEL
from calibration.io.samples import JOINT_COLUMNS, ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.robots import RobotModel
from service.config.gates import GateConfig, checked_setting
from service.runs.validation import compare_predictions, fitted_planes, solved_planes

GATE_NAMES = ("verdict", "held_out", "identified", "jump")
Outcome = Literal["activate", "reject", "park"]
# A candidate whose first failing gate is one of these is parked for an operator; any
# other failing gate rejects it.
PARKING_GATES = ("jump",)


def held_out_mask(n: int, every: int) -> np.ndarray:
    """Return which of a run's ``n`` contacts are held out: every ``every``-th one.

    Returns
    -------
    ndarray, shape (n,), bool
        True at indices ``every - 1, 2 every - 1, ...`` (the fifth, tenth, ...
        for 5); all False when ``n < every``.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
        raise InputError("contacts", f"the number of contacts must be an integer >= 0, got {n!r}")
    every = int(checked_setting("held_out_every", every))
    return np.arange(n) % every == every - 1


@dataclass(frozen=True, kw_only=True)
class Gate:
    """One gate's result: whether it passed, why, and the figures it judged by."""

    name: str
    passed: bool
    reason: str  # one line, with the numbers
    figures: dict[str, Any]  # JSON-ready

    def to_json(self) -> dict[str, Any]:
        """Return ``{"name", "passed", "reason", "figures"}``."""
        return asdict(self)


@dataclass(frozen=True)
class GateReport:
    """All four gates in order and the outcome the first failing one decides."""

    gates: tuple[Gate, ...]
    outcome: Outcome

    @classmethod
    def decide(cls, gates: tuple[Gate, ...]) -> GateReport:
        """Return the report of ``gates`` (in :data:`GATE_NAMES` order) with its outcome."""
        if tuple(g.name for g in gates) != GATE_NAMES:
            raise ValueError(f"gates must be {GATE_NAMES}, got {tuple(g.name for g in gates)}")
        failed = next((g for g in gates if not g.passed), None)
        if failed is None:
            return cls(gates, "activate")
        return cls(gates, "park" if failed.name in PARKING_GATES else "reject")

    @property
    def deciding(self) -> Gate | None:
        """Return the first failing gate (the one that decided), or None when all passed."""
        return next((g for g in self.gates if not g.passed), None)

    def to_json(self) -> dict[str, Any]:
        """Return ``{"outcome", "decided_by", "gates": [...]}``, JSON-ready."""
        decided_by = None if self.deciding is None else self.deciding.name
        gates = [g.to_json() for g in self.gates]
        return {"outcome": self.outcome, "decided_by": decided_by, "gates": gates}

    def summary(self) -> str:
        """Return one line: the outcome, and the gate that failed first and why."""
        deciding = self.deciding
        if deciding is None:
            return f"activate: all {len(self.gates)} gates passed ({', '.join(GATE_NAMES)})"
        line = f"{self.outcome}: gate {deciding.name} failed: {deciding.reason}"
        return " ".join(line.split())


def _joints(mask: np.ndarray) -> list[str]:
    return [JOINT_COLUMNS[j] for j in np.flatnonzero(mask)]


def verdict_gate(result: CalibrationResult) -> Gate:
    """Return the verdict gate: the solve's own verdict is ok."""
    ok, reasons = result.verdict.ok, list(result.verdict.reasons)
    reason = "the solve's verdict is ok" if ok else "the solve's verdict is not ok: "
    figures = {"reasons": reasons}
    return Gate(name="verdict", passed=ok, reason=reason + "; ".join(reasons), figures=figures)


def held_out_gate(
    setup: CellSetup,
    result: CalibrationResult,
    held_out: ContactSamples,
    fit: ContactSamples,
    active_offsets: np.ndarray,
    config: GateConfig,
    noise: NoiseModel,
    active_robot: RobotModel | None = None,
) -> Gate:
    """Return the held-out gate: the candidate predicts the held-out contacts better by T.

    Each version predicts with its own arm: the candidate's identified model,
    the active version's (``active_robot``, the setup's nominal arm by default).
    """
    margin = config.held_out_margin
    if len(held_out) == 0:
        return Gate(
            name="held_out",
            passed=False,
            reason=f"no contact was held out (every {config.held_out_every}th of the run is; "
            f"the fit had {len(fit)}): the candidate cannot be tested on unseen contacts",
            figures={"n_held_out": 0, "margin": margin},
        )
    active_setup = setup if active_robot is None else replace(setup, robot=active_robot)
    candidate_setup = replace(setup, robot=result.robot(setup.robot))
    active_planes = fitted_planes(active_setup, fit.subset(result.inliers), active_offsets, noise)
    comparison = compare_predictions(
        held_out,
        (candidate_setup, result.offsets, solved_planes(result)),
        (active_setup, active_offsets, active_planes),
        noise,
    )
    figures = {**comparison.to_json(), "margin": margin}
    m, t, c = comparison.n_held_out, comparison.t, comparison
    figures_text = f"T = {t:.3g}, RMS {c.rms_candidate_m * 1e6:.3g} um against active's "
    figures_text += f"{c.rms_active_m * 1e6:.3g} um"
    passed = bool(t > margin)  # NaN (identical predictions) fails
    if passed:
        reason = f"the candidate predicts the {m} held-out contacts better than the active "
        reason += f"version: {figures_text}, T above the margin {margin:g}"
    elif math.isnan(t):
        reason = f"the candidate predicts the {m} held-out contacts exactly as the active "
        reason += "version does: nothing to gain"
    else:
        reason = f"the candidate does not predict the {m} held-out contacts better than the "
        reason += f"active version beyond the noise: {figures_text}, T not above {margin:g}"
    if not passed and comparison.active_within_noise:
        reason += (
            f"; the active version already predicts them within the noise (chi-square "
            f"{comparison.chi2_active:.3g} for {m} contacts, below {comparison.chi2_limit:.3g} at "
            f"the {CHI2_LEVEL:.1%} level): nothing to gain"
        )
    return Gate(name="held_out", passed=passed, reason=reason, figures=figures)


def identified_gate(result: CalibrationResult, expected_identifiable: np.ndarray) -> Gate:
    """Return the identified gate: every offset expected to be identifiable is identified."""
    missing = expected_identifiable & ~result.identifiable
    figures = {
        "expected": _joints(expected_identifiable),
        "identified": _joints(result.identifiable),
        "missing": _joints(missing),
    }
    # The solve explains each unidentified offset, in the order of the joints.
    why = dict(zip(np.flatnonzero(~result.identifiable).tolist(), result.reasons, strict=False))
    explained = "; ".join(
        f"{JOINT_COLUMNS[j]}: {why.get(int(j), '')}" for j in np.flatnonzero(missing)
    )
    reason = f"every expected offset is identified ({', '.join(figures['expected'])})"
    if missing.any():
        reason = f"{', '.join(figures['missing'])} expected to be identified but not: {explained}"
    return Gate(name="identified", passed=not missing.any(), reason=reason, figures=figures)


def jump_gate(result: CalibrationResult, active_offsets: np.ndarray, config: GateConfig) -> Gate:
    """Return the jump gate: no identified offset moved further than ``max_jump_rad``."""
    bound = config.max_jump_rad
    identified = result.identifiable
    jump = np.abs(result.offsets - active_offsets)
    over = identified & (jump > bound)
    figures: dict[str, Any] = {
        "jump_rad": [float(d) if ok else None for ok, d in zip(identified, jump, strict=True)],
        "bound_rad": bound,
        "largest_joint": None,
        "largest_jump_rad": None,
    }
    if not identified.any():
        return Gate(name="jump", passed=True, reason="no offset is identified", figures=figures)
    largest = int(np.flatnonzero(identified)[np.argmax(jump[identified])])
    figures.update(largest_joint=JOINT_COLUMNS[largest], largest_jump_rad=float(jump[largest]))
    bound_text = f"the bound of {bound * 1e3:.3g} mrad"
    reason = f"the largest change from the active version is {JOINT_COLUMNS[largest]} by "
    reason += f"{jump[largest] * 1e3:.3g} mrad, within {bound_text}"
    if over.any():
        order = sorted(np.flatnonzero(over), key=lambda j: -jump[j])
        moved = ", ".join(f"{JOINT_COLUMNS[j]} by {jump[j] * 1e3:.3g} mrad" for j in order)
        reason = f"offsets moved from the active version beyond {bound_text}: {moved} "
        reason += "(a crash, a swapped motor or a bad plate, not drift: an operator decides)"
    return Gate(name="jump", passed=not over.any(), reason=reason, figures=figures)


def _checked_contacts(setup: CellSetup, samples: ContactSamples, what: str) -> None:
    """Raise InputError when contacts name a plate the setup lacks or hold non-finite readings."""
    plates = samples.plate_index
    if np.any((plates < 0) | (plates >= len(setup.plates))):
        raise InputError(what, "a contact names a plate the setup does not have")
    if not np.all(np.isfinite(samples.q_read)):
        raise InputError(what, "joint readings hold NaN or infinite values")


def _checked_inputs(setup, result, held_out, fit, active_offsets, expected_identifiable):
    """Return the active offsets and the expected mask as arrays after checking every input."""
    active = np.asarray(active_offsets, dtype=float)
    if active.shape != (N_OFFSETS,) or not np.all(np.isfinite(active)):
        raise InputError(
            "active offsets", f"must be 6 finite numbers [rad], got {active_offsets!r}"
        )
    expected = np.asarray(expected_identifiable)
    if expected.shape != (N_OFFSETS,) or expected.dtype != bool:
        raise InputError(
            "expected identifiable", f"must be 6 booleans, got {expected_identifiable!r}"
        )
    _checked_contacts(setup, held_out, "held-out contacts")
    _checked_contacts(setup, fit, "fit contacts")
    if len(result.inliers) != len(fit):
        raise InputError(
            "fit contacts",
            f"{len(fit)} given, but the result was solved from {len(result.inliers)} contacts",
        )
    if len(result.planes) != len(setup.plates):
        raise InputError(
            "result", f"has {len(result.planes)} planes for the setup's {len(setup.plates)} plates"
        )
    return active, expected


def evaluate_gates(
    setup: CellSetup,
    result: CalibrationResult,
    held_out: ContactSamples,
    fit: ContactSamples,
    active_offsets: np.ndarray,
    expected_identifiable: np.ndarray,
    config: GateConfig,
    noise: NoiseModel,
    active_robot: RobotModel | None = None,
) -> GateReport:
    """Return the four gates of a candidate against the active version, and the outcome.

    Parameters
    ----------
    result : CalibrationResult
        The candidate: the solve of ``fit`` on ``setup`` with ``noise``.
    held_out : ContactSamples
        The run's contacts kept out of the fit (:func:`held_out_mask`).
    fit : ContactSamples
        The contacts ``result`` was solved from, in the same order.
    active_offsets : ndarray, shape (6,) [rad]
        The offsets of the active version.
    expected_identifiable : ndarray, shape (6,), bool
        The offsets this robot's setup is expected to identify.
    noise : NoiseModel
        The noise model the solve used.
    active_robot : RobotModel, optional
        The active version's arm (its placement errors applied); the setup's
        nominal arm by default.

    Raises
    ------
    InputError
        Naming the input that is malformed or does not belong to ``result``.
    """
    active, expected = _checked_inputs(
        setup, result, held_out, fit, active_offsets, expected_identifiable
    )
    return GateReport.decide(
        (
            verdict_gate(result),
            held_out_gate(setup, result, held_out, fit, active, config, noise, active_robot),
            identified_gate(result, expected),
            jump_gate(result, active, config),
        )
    )
