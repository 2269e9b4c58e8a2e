"""The file commands: ``solve``, ``synth``, ``plan``, ``advise`` and ``ur-model``.

Each is a typed function that reads and writes files and returns what it
produced, never prints and never exits: formatting and exit codes are the
caller's (the CLI, later the HTTP API). Errors are the domain errors of
:mod:`calibration.errors` and :mod:`service.drivers.errors`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from calibration.design.advise import Advice, advise, tcp_error_rms, workspace_configurations
from calibration.design.design import Criterion, Design, candidate_pool, select
from calibration.design.model_advice import CELL_NOISE
from calibration.design.synthetic import synthesize_chunks
from calibration.errors import InputError
from calibration.identify.kinematic import solve_model
from calibration.identify.noise import declared_noise
from calibration.identify.solver import CalibrationResult, NoiseModel, SolveOptions
from calibration.identify.verdict import MAX_TCP_ERROR_M
from calibration.io.atomic import write_all, write_text
from calibration.io.export import URCalibration, calibrated_urdf, offsets_json, ur_calibration
from calibration.io.samples import ContactSamples, load_samples, write_poses, write_samples
from calibration.io.setup import CellSetup, load_setup
from calibration.models.robots import RobotModel
from service.drivers.ur_primary import (
    DEFAULT_TIMEOUT_S,
    PRIMARY_PORT,
    ControllerKinematics,
    check_plausible,
    read_controller_kinematics,
)

NoiseKind = Literal["uniform", "gauss"]
PAPER_HALF_WIDTHS = (0.0005, 0.001)  # Lind (2012): +-0.0005 rad, +-0.001 m, uniform


@dataclass(frozen=True, eq=False, kw_only=True)
class SolveOutcome:
    """What ``zerocal solve`` produced; ``exported`` lists the files written."""

    setup: CellSetup
    samples: ContactSamples
    result: CalibrationResult
    exported: tuple[Path, ...]
    ur: URCalibration | None = None  # the UR calibration written, with its fit


def noise_model(q_noise: float | None, p_noise: float | None, kind: NoiseKind) -> NoiseModel | None:
    """Return the noise model of the given levels (half-widths or std by ``kind``)."""
    if q_noise is None and p_noise is None:
        return None
    q, p = q_noise or 0.0, p_noise or 0.0
    if not (np.isfinite(q) and np.isfinite(p)) or q < 0 or p < 0:
        raise InputError("--q-noise/--p-noise", f"noise levels must be finite and >= 0: {q}, {p}")
    if q == 0 and p == 0:
        raise InputError(
            "--q-noise/--p-noise", "give a positive --q-noise or --p-noise, or neither"
        )
    return NoiseModel.uniform(q, p) if kind == "uniform" else NoiseModel(q, p)


def solve_files(
    setup_path: Path,
    samples_path: Path,
    *,
    q_noise: float | None = None,
    p_noise: float | None = None,
    noise: NoiseKind = "uniform",
    prior_offsets: np.ndarray | None = None,
    loss: Literal["cauchy", "huber", "linear"] = "cauchy",
    model: str = "auto",
    max_tcp_error_m: float = MAX_TCP_ERROR_M,
    export_urdf: Path | None = None,
    export_json: Path | None = None,
    export_ur: Path | None = None,
    export_anyway: bool = False,
) -> SolveOutcome:
    """Return the identification from a setup file and a samples file.

    ``model``: the level to identify (``calibration.identify.kinematic.MODEL_CHOICES``);
    the exports write the whole identified model.

    Writes the calibrated URDF and the offsets JSON when asked, all or
    neither, and only after the solve succeeded with a verdict that is ok (or
    ``export_anyway``); neither may be an input.
    """
    _distinct_exports(export_urdf, export_json, export_ur)
    setup = load_setup(setup_path)
    samples = load_samples(samples_path, setup)
    result = solve_model(
        setup,
        samples,
        model=model,
        max_tcp_error_m=max_tcp_error_m,
        noise=noise_model(q_noise, p_noise, noise),
        prior_offsets=prior_offsets,
        options=SolveOptions(loss=loss),
    )
    exports: dict[Path, str] = {}
    ur = None
    if result.verdict.ok or export_anyway:
        kinematics = result.kinematic_model()
        if export_ur is not None:  # a non-UR arm is refused before anything is written
            ur = ur_calibration(setup.robot, kinematics)
            exports[export_ur] = ur.conf_text()
        if export_urdf is not None:
            exports[export_urdf] = calibrated_urdf(setup.robot, kinematics)
        if export_json is not None:
            exports[export_json] = offsets_json(
                setup.robot, kinematics, result.std, result.identifiable, ur=ur
            )
    if exports:
        write_all(exports, inputs=(setup_path, samples_path, setup.robot.urdf_path))
    return SolveOutcome(setup=setup, samples=samples, result=result, exported=tuple(exports), ur=ur)


def _distinct_exports(*paths: Path | None) -> None:
    """Refuse two exports to one file: the second would silently replace the first."""
    given = [p for p in paths if p is not None]
    # realpath: "a.json", "./a.json" and a link to it are all the same file.
    real = [os.path.realpath(p) for p in given]
    for k, path in enumerate(real):
        if path in real[:k]:
            raise InputError(
                "--export-urdf/--export-json/--export-ur-calibration",
                f"two exports name the same file ({given[k]}); give each export its own file",
            )


@dataclass(frozen=True, eq=False, kw_only=True)
class SynthOutcome:
    """What ``zerocal synth`` wrote: ``len()`` is the number of contacts."""

    contacts: int
    output: Path

    def __len__(self) -> int:
        return self.contacts

    def to_json(self) -> dict[str, object]:
        """Return the file written and its number of contacts."""
        return {"output": str(self.output), "contacts": self.contacts}


def synth_file(
    setup_path: Path,
    output: Path,
    *,
    n: int,
    true_offsets: np.ndarray,
    q_noise: float,
    p_noise: float,
    noise: NoiseKind,
    seed: int,
    cone_deg: float = 25.0,
) -> SynthOutcome:
    """Write ``n`` synthetic noisy contacts with known truth to ``output``.

    Generated and written in chunks (bounded memory for any ``n``); the file
    appears only when complete.
    """
    if n < 1:
        raise InputError("-n/--count", f"must be at least 1, got {n}")
    setup = load_setup(setup_path)
    chunks = synthesize_chunks(
        setup,
        n,
        true_offsets,
        np.random.default_rng(seed),
        q_noise=q_noise,
        p_noise=p_noise,
        noise=noise,
        cone_deg=cone_deg,
    )
    written = write_samples(output, chunks, setup, inputs=(setup_path, setup.robot.urdf_path))
    return SynthOutcome(contacts=written, output=output)


@dataclass(frozen=True, eq=False, kw_only=True)
class PlanOutcome:
    """What ``zerocal plan`` produced."""

    setup: CellSetup
    design: Design
    tcp_error_m: float  # predicted RMS TCP error over the workspace
    output: Path
    skipped: int = 0  # candidates of the pool that could not be reached or stood off from
    skipped_summary: str = ""  # the same, per plate and reason, in words ("" when none)

    def to_json(self) -> dict[str, object]:
        """Return the plan's figures: poses written, predicted std, TCP error, cell time."""
        design = self.design
        return {
            "output": str(self.output),
            "poses": len(design.poses),
            "criterion": design.criterion,
            "std": [
                float(s) if ok else None
                for s, ok in zip(design.std, design.identifiable, strict=True)
            ],
            "identifiable": design.identifiable.tolist(),
            "predicted_rms_rad": design.rms_error,
            "predicted_tcp_error_m": self.tcp_error_m,
            "cell_time_s": design.cell_time_s,
            "transit_rad": design.transit_rad,
            "skipped_candidates": self.skipped,
        }


def plan_file(
    setup_path: Path,
    output: Path,
    *,
    n: int,
    criterion: Criterion = "A",
    seed: int = 0,
    pool: int = 5000,
    q_noise: float = 0.0005,
    p_noise: float = 0.001,
    noise: NoiseKind = "uniform",
    budget_s: float | None = None,
) -> PlanOutcome:
    """Choose ``n`` contact poses by optimal design and write them to ``output`` (CSV).

    With ``budget_s`` at most ``n`` poses whose estimated cell time fits the budget.
    """
    if pool < n:
        raise InputError("--pool", f"--pool ({pool}) must be at least -n/--count ({n})")
    setup = load_setup(setup_path)
    model = noise_model(q_noise, p_noise, noise)
    if model is None:
        raise InputError("--q-noise/--p-noise", "plan needs a noise model")
    rng = np.random.default_rng(seed)
    candidates = candidate_pool(setup, pool, rng)
    design = select(
        setup,
        candidates,
        n,
        criterion=criterion,
        q_std=model.q_std,
        p_std=model.p_std,
        time_budget_s=budget_s,
    )
    write_poses(
        output,
        design.poses.plate_index,
        design.poses.q,
        setup,
        inputs=(setup_path, setup.robot.urdf_path),
    )
    workspace = workspace_configurations(setup.robot, 500, rng)
    tcp = tcp_error_rms(setup.robot, setup.probe.tcp_in_flange, design.covariance, workspace)
    return PlanOutcome(
        setup=setup,
        design=design,
        tcp_error_m=tcp,
        output=output,
        skipped=candidates.n_skipped,
        skipped_summary=candidates.skipped_summary(),
    )


def advise_file(
    setup_path: Path,
    *,
    seed: int = 0,
    q_noise: float | None = None,
    p_noise: float | None = None,
    noise: NoiseKind = "uniform",
    model: str | None = "geometric",
) -> Advice:
    """Return what the setup in ``setup_path`` can identify, how well, and what would help.

    Without noise levels the offsets' advice takes the paper's (+-0.0005 rad,
    +-0.001 m uniform) and the model level's the setup's ``[noise]``, else a
    calibrated cell's (:data:`calibration.design.model_advice.CELL_NOISE`);
    with either given, both take the given ones (the other the paper's).
    ``model``: the level to advise for beyond the offsets (None for none).
    """
    setup = load_setup(setup_path)
    given = q_noise is not None or p_noise is not None
    q = PAPER_HALF_WIDTHS[0] if q_noise is None else q_noise
    p = PAPER_HALF_WIDTHS[1] if p_noise is None else p_noise
    offsets_noise = noise_model(q, p, noise)
    if offsets_noise is None:
        raise InputError("--q-noise/--p-noise", "advise needs a noise model")
    return advise(
        setup,
        np.random.default_rng(seed),
        q_std=offsets_noise.q_std,
        p_std=offsets_noise.p_std,
        model=model,
        model_noise=offsets_noise if given else declared_noise(setup) or CELL_NOISE,
    )


@dataclass(frozen=True, eq=False, kw_only=True)
class ControllerModelOutcome:
    """What ``zerocal ur-model`` produced."""

    kinematics: ControllerKinematics
    model: RobotModel
    deviation_m: float  # largest flange difference from the family's nominal DH [m]
    host: str
    family: str
    output: Path

    def to_json(self) -> dict[str, object]:
        """Return the controller's DH table, its calibration tags and the deviation."""
        kin = self.kinematics
        return {
            "output": str(self.output),
            "host": self.host,
            "family": self.family,
            "theta": kin.theta.tolist(),
            "a": kin.a.tolist(),
            "d": kin.d.tolist(),
            "alpha": kin.alpha.tolist(),
            "checksums": list(kin.checksums),
            "calibration_status": kin.calibration_status,
            "deviation_m": self.deviation_m,
        }


def ur_model_file(
    host: str,
    family: str,
    output: Path,
    *,
    port: int = PRIMARY_PORT,
    timeout: float = DEFAULT_TIMEOUT_S,
) -> ControllerModelOutcome:
    """Read a UR controller's calibrated kinematics and write them as a URDF.

    The URDF is the nominal model for a cell setup (``urdf = ...``,
    ``tip_frame = "tool0"``): zerocal's offsets are then identified on top of
    the controller's own calibration. ``timeout`` [s] bounds the whole read.
    Kinematics implausible for ``family`` are refused and nothing is written.

    Raises
    ------
    RobotConnectionLost, RobotError, ImplausibleKinematics, InputError
    """
    kinematics = read_controller_kinematics(host, port, timeout)
    deviation = check_plausible(kinematics, family, f"{host}:{port}")
    model = kinematics.model(family)
    write_text(output, calibrated_urdf(model, np.zeros(6)))
    return ControllerModelOutcome(
        kinematics=kinematics,
        model=model,
        deviation_m=deviation,
        host=host,
        family=family,
        output=output,
    )
