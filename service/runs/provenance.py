"""What a stored version carries of its solve, and how to solve it again from the store.

A calibration run keeps beside its contacts what its solve was given (the
noise model, the prior offsets and the model level it asked for:
:func:`solve_config`, in the run's ``solve_config``); its candidate keeps the
solve's model and figures (:func:`version_payload`). :func:`resolve_version`
solves a stored version again from its run's stored fit contacts with the same
inputs, at the version's own level: the model comes out the same (the solve
is deterministic; the store keeps 64-bit floats).

Whatever measures with a version measures with its whole model:
:func:`version_setup` is the setup with the version's arm (the nominal one
with its placement errors), :func:`version_planes` the planes it estimated.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from calibration.identify.kinematic import solve_model
from calibration.identify.noise import NoiseModel
from calibration.identify.problem import Planes
from calibration.identify.result import CalibrationResult
from calibration.io.setup import CellSetup
from service.runs.gates import GateReport
from service.runs.journal import stored_samples
from service.store.identity import software_version
from service.store.models import ContactRole, Run
from service.store.registry import RegistryError, VersionRecord

SOLVE_CONFIG_VERSION = 1


def solve_config(
    noise: NoiseModel, prior_offsets: np.ndarray, model: str = "auto"
) -> dict[str, Any]:
    """Return the solve inputs a run keeps: noise [rad, m], prior offsets [rad], the level asked.

    A run kept before levels holds no ``model``: it solved the offsets.
    """
    return {
        "format": SOLVE_CONFIG_VERSION,
        "noise": {"q_std_rad": float(noise.q_std), "p_std_m": float(noise.p_std)},
        "prior_offsets": [float(v) for v in prior_offsets],
        "model": model,
    }


def version_payload(solved: CalibrationResult, report: GateReport) -> dict[str, Any]:
    """Return the candidate's columns for :func:`service.store.registry.add_candidate`.

    The verdict column holds the solve's verdict and the gates (each with its
    reason); the residuals column the per-contact residuals and the plane
    estimates (a check with this version measures against those planes).
    """
    obs = solved.observability
    return {
        "model": solved.kinematic_model(),
        "observability": {
            "identifiable": solved.identifiable.tolist(),
            "reasons": list(solved.reasons),
            "singular_values": obs.singular_values.tolist(),
            "o1": obs.o1,
            "o3": obs.o3,
            "o4": obs.o4,
            "condition_number": obs.condition_number,
        },
        "verdict": {**solved.verdict.to_json(), "gates": report.to_json()},
        "residuals": {
            "rms_m": solved.residual_rms_m,
            "sigma_scale": solved.sigma_scale,
            "per_contact_m": solved.residuals.tolist(),
            "outliers": solved.outliers.tolist(),
            "planes": {p.name: p.to_json() for p in solved.planes},
        },
        "software_version": software_version(),
    }


def learned_noise(session: Session, configured: NoiseModel, active: VersionRecord) -> NoiseModel:
    """Return the noise model a robot's next calibration is weighed and judged with.

    Learned from its own accepted residuals: the active version's solve kept
    the noise it used (its run's ``solve_config``) and its residual scale; a
    scale above 1 says the contacts are that much noisier than the model, so
    the model is scaled by it. Never below ``configured`` (the robot's
    settings), and ``configured`` itself when the active version was not
    solved here (version 0, an imported one) or kept no solve inputs.
    """
    scale = (active.residuals or {}).get("sigma_scale")
    if active.run is None or not isinstance(scale, int | float) or not np.isfinite(scale):
        return configured
    config = session.get_one(Run, active.run).solve_config
    if not config or config.get("format") != SOLVE_CONFIG_VERSION:
        return configured
    used = config["noise"]
    factor = max(float(scale), 1.0)
    return NoiseModel(
        q_std=max(configured.q_std, float(used["q_std_rad"]) * factor),
        p_std=max(configured.p_std, float(used["p_std_m"]) * factor),
    )


def version_setup(setup: CellSetup, version: VersionRecord) -> CellSetup:
    """Return ``setup`` with ``version``'s arm: the nominal one with its placement errors."""
    robot = version.model.robot_model(setup.robot)
    return setup if robot is setup.robot else replace(setup, robot=robot)


def version_planes(setup: CellSetup, version: VersionRecord) -> Planes:
    """Return the planes to measure against with ``version``: its estimates, else the setup's."""
    planes = Planes.from_setup(setup)
    stored = (version.residuals or {}).get("planes", {})
    normals, heights = planes.normals.copy(), planes.heights.copy()
    for k, plate in enumerate(setup.plates):
        estimate = stored.get(plate.name)
        if estimate and estimate.get("estimated"):
            normals[k] = np.asarray(estimate["normal"], dtype=float)
            heights[k] = float(estimate["height_m"])
    return Planes(normals, heights)


def resolve_version(
    session: Session, setup: CellSetup, version: VersionRecord
) -> CalibrationResult:
    """Solve ``version`` again from its run's stored fit contacts and solve inputs."""
    if version.run is None:
        raise RegistryError(f"robot {version.robot!r}", f"version {version.version} has no run")
    run = session.get_one(Run, version.run)
    config = run.solve_config
    if not config or config.get("format") != SOLVE_CONFIG_VERSION:
        raise RegistryError(f"run {run.id}", "keeps no solve inputs this zerocal can read")
    names = [p.name for p in setup.plates]
    fit, _ = stored_samples(session, run.id, names, [ContactRole.FIT])
    noise = NoiseModel(q_std=config["noise"]["q_std_rad"], p_std=config["noise"]["p_std_m"])
    return solve_model(
        setup,
        fit,
        model=version.model.level,
        noise=noise,
        prior_offsets=np.asarray(config["prior_offsets"]),
    )
