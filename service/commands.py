"""The zerocal commands as typed functions; the CLI (and later the API) only dispatch.

Each returns values, never prints: formatting is the caller's job.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from calibration.export import calibrated_urdf, offsets_json, write_atomic
from calibration.sampler import synthesize
from calibration.samples import ContactSamples, load_samples, write_samples
from calibration.setup import CellSetup, load_setup
from calibration.solver import CalibrationResult, NoiseModel, SolveOptions, solve

NoiseKind = Literal["uniform", "gauss"]


@dataclass(frozen=True, eq=False)
class SolveOutcome:
    """What ``zerocal solve`` produced."""

    setup: CellSetup
    samples: ContactSamples
    result: CalibrationResult


def noise_model(q_noise: float | None, p_noise: float | None, kind: NoiseKind) -> NoiseModel | None:
    """Return the noise model of the given levels (half-widths or std by ``kind``)."""
    if q_noise is None and p_noise is None:
        return None
    q, p = q_noise or 0.0, p_noise or 0.0
    if q < 0 or p < 0:
        raise ValueError("noise levels must be non-negative")
    if q == 0 and p == 0:
        raise ValueError("give a positive --q-noise or --p-noise, or neither")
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
    export_urdf: Path | None = None,
    export_json: Path | None = None,
) -> SolveOutcome:
    """Return the identification from a setup file and a samples file.

    Writes the calibrated URDF and the offsets JSON when asked, each
    atomically and only after the solve succeeded.
    """
    setup = load_setup(setup_path)
    samples = load_samples(samples_path, setup)
    result = solve(
        setup,
        samples,
        noise=noise_model(q_noise, p_noise, noise),
        prior_offsets=prior_offsets,
        options=SolveOptions(loss=loss),
    )
    if export_urdf is not None:
        write_atomic(export_urdf, calibrated_urdf(setup.robot, result.offsets))
    if export_json is not None:
        write_atomic(
            export_json,
            offsets_json(setup.robot, result.offsets, result.std, result.identifiable),
        )
    return SolveOutcome(setup, samples, result)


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
) -> ContactSamples:
    """Write ``n`` synthetic noisy contacts with known truth to ``output``; return them."""
    if n < 1:
        raise ValueError(f"--n must be at least 1, got {n}")
    setup = load_setup(setup_path)
    samples, _ = synthesize(
        setup,
        n,
        true_offsets,
        np.random.default_rng(seed),
        q_noise=q_noise,
        p_noise=p_noise,
        noise=noise,
        cone_deg=cone_deg,
    )
    write_samples(output, samples, setup)
    return samples
