"""Lind's (2012) experiment: noise grid x sub-sample sizes x repeated calibrations.

Protocol of the paper's section 4: a pool of contacts is sampled once; for
every position noise ``dp`` (uniform in +-dp along the plate normal) and
joint-reading noise ``dq`` (uniform in +-dq on every joint) the pool is
perturbed; random sub-samples of each size are calibrated ``runs`` times, and
the RMS error of the identified offsets against the true ones is recorded with
the observability (minimum singular value). Table 1 is, per noise pair, the
average over sub-sample sizes 70..130 of the worst of the runs.

zerocal adds what the paper lacks: each run's error predicted by the
linearised covariance of its own sub-sample, so a reader sees how close to
the limit the method runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from calibration.errors import ZerocalError
from calibration.identify.noise import NoiseModel
from calibration.identify.observability import predicted_covariance
from calibration.identify.solver import solve
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.kinematics import tcp_along_normals

PAPER_Q_NOISE = (0.0005, 0.001, 0.002)  # [rad]
PAPER_P_NOISE = (0.0005, 0.001, 0.002)  # [m]
# Table 1 of the paper, rows q noise, columns p noise [rad].
PAPER_TABLE1 = np.array(
    [
        [0.00570, 0.00983, 0.01627],
        [0.00922, 0.01215, 0.01910],
        [0.01791, 0.01670, 0.02248],
    ]
)
TABLE_SIZES = (70, 130)


@dataclass(frozen=True, kw_only=True)
class Run:
    """One calibration of the study."""

    q_noise: float
    p_noise: float
    size: int
    run: int
    rms_error_rad: float
    predicted_rms_rad: float
    min_singular_value: float
    identifiable: int
    error: str = ""  # why this calibration failed (its figures are then NaN)


def perturb(
    setup: CellSetup,
    samples: ContactSamples,
    rng: np.random.Generator,
    q_noise: float,
    p_noise: float,
) -> ContactSamples:
    """Return the samples with Lind's noise added (uniform half-widths [rad], [m]).

    Position noise moves each contact's probe centre along its plate normal:
    the readings change by the minimum-norm joint step that moves the nominal
    model's TCP by that distance (offsets are small, so the true arm moves the
    same to first order).
    """
    n = len(samples)
    q = samples.q_read.copy()
    if p_noise > 0:
        normals = np.array([setup.plates[k].normal for k in samples.plate_index])
        shift = rng.uniform(-p_noise, p_noise, n)
        _, rows = tcp_along_normals(setup.robot, q, setup.probe.tcp_in_flange, normals)
        q += rows * (shift / np.einsum("ij,ij->i", rows, rows))[:, None]
    q += rng.uniform(-q_noise, q_noise, (n, 6))
    return ContactSamples(plate_index=samples.plate_index, q_read=q)


def run_study(
    setup: CellSetup,
    pool: ContactSamples,
    true_offsets: np.ndarray,
    rng: np.random.Generator,
    *,
    sizes: tuple[int, ...],
    q_noises: tuple[float, ...] = PAPER_Q_NOISE,
    p_noises: tuple[float, ...] = PAPER_P_NOISE,
    runs: int = 10,
    progress: Callable[[int, int], None] | None = None,
) -> list[Run]:
    """Return every calibration of the study (see the module docstring).

    Parameters
    ----------
    pool : ContactSamples
        The sampled contacts (readings as the cell reported them).
    true_offsets : ndarray, shape (6,)
        The cell's true offsets [rad] (known on an emulated cell).
    progress : callable, optional
        Called with (done, total) after each calibration.
    """
    if max(sizes) > len(pool):
        raise ValueError(f"sub-sample size {max(sizes)} exceeds the pool of {len(pool)}")
    total = len(q_noises) * len(p_noises) * len(sizes) * runs
    out: list[Run] = []
    for dq in q_noises:
        for dp in p_noises:
            noisy = perturb(setup, pool, rng, dq, dp)
            noise = NoiseModel.uniform(dq, dp)
            for size in sizes:
                for k in range(runs):
                    rows = rng.choice(len(pool), size, replace=False)
                    sub = noisy.subset(rows)
                    try:
                        result = solve(setup, sub, noise=noise)
                    except ZerocalError as exc:  # e.g. too few contacts at this size
                        nan = float("nan")
                        out.append(
                            Run(
                                q_noise=dq,
                                p_noise=dp,
                                size=size,
                                run=k,
                                rms_error_rad=nan,
                                predicted_rms_rad=nan,
                                min_singular_value=nan,
                                identifiable=0,
                                error=str(exc),
                            )
                        )
                        if progress is not None:
                            progress(len(out), total)
                        continue
                    free = result.identifiable
                    err = result.offsets[free] - true_offsets[free]
                    cov, _ = predicted_covariance(
                        setup,
                        pool.q_read[rows] + true_offsets,
                        pool.plate_index[rows],
                        noise,
                    )
                    out.append(
                        Run(
                            q_noise=dq,
                            p_noise=dp,
                            size=size,
                            run=k,
                            rms_error_rad=float(np.sqrt(np.mean(err**2))),
                            predicted_rms_rad=float(np.sqrt(np.trace(cov) / free.sum())),
                            min_singular_value=result.observability.o3,
                            identifiable=int(free.sum()),
                        )
                    )
                    if progress is not None:
                        progress(len(out), total)
    return out


def table1(runs: list[Run], q_noises=PAPER_Q_NOISE, p_noises=PAPER_P_NOISE) -> np.ndarray:
    """Return Table 1: per (q noise, p noise), the mean over sizes 70..130 of the worst run."""
    table = np.full((len(q_noises), len(p_noises)), np.nan)
    for i, dq in enumerate(q_noises):
        for j, dp in enumerate(p_noises):
            worst: dict[int, float] = {}
            for r in runs:
                if (
                    r.q_noise == dq
                    and r.p_noise == dp
                    and TABLE_SIZES[0] <= r.size <= TABLE_SIZES[1]
                    and not r.error
                ):
                    worst[r.size] = max(worst.get(r.size, 0.0), r.rms_error_rad)
            if worst:
                table[i, j] = float(np.mean(list(worst.values())))
    return table
