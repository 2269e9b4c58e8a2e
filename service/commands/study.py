"""The study command, ``zerocal study``: Lind's Table 1 and Figure 2 on the emulated cell.

A pool of random contacts is probed once on the MuJoCo cell (as the paper
sampled its emulated setup), then the noise grid and sub-sample sizes of
:mod:`calibration.identify.study` run on it. Writes the raw runs (CSV), Figure 2a
(observability against sample size) and Figure 2b (RMS error against
observability, with the error the linearised covariance predicts) as PNG.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from calibration.design.sampler import sample_contact_poses
from calibration.errors import InputError
from calibration.identify.solver import solve
from calibration.identify.study import (
    PAPER_P_NOISE,
    PAPER_Q_NOISE,
    PAPER_TABLE1,
    Run,
    run_study,
    table1,
)
from calibration.io.atomic import write_all
from calibration.io.setup import CellSetup, load_setup, parse_setup
from calibration.probing.procedure import probe_contacts
from calibration.probing.result import ProbingProgress
from service.commands.cell import DEFAULT_TRUE_OFFSETS
from service.core.files import read_toml
from sim.config import emulator_config
from sim.emulator import Emulator

if TYPE_CHECKING:
    from matplotlib.figure import Figure

FIGURE_NOISE = (0.0005, 0.001)  # the paper's Figure 2: dq = 0.0005 rad, dp = 0.001 m
# The paper's situation (calibration/identify/paper_cell.toml, the example cell):
# one tilted plate beside a UR5 and a probe 30 mm off the flange axis.
PAPER_CELL = Path(str(resources.files("calibration.identify").joinpath("paper_cell.toml")))


@dataclass(frozen=True, eq=False, kw_only=True)
class StudyOutcome:
    """What ``zerocal study`` produced."""

    runs: list[Run]
    table: np.ndarray  # (3, 3) Table 1 [rad]
    identifiable: int
    reasons: tuple[str, ...]  # why the other offsets are not identifiable
    pool_size: int
    probe_s: float
    study_s: float
    files: tuple[Path, ...]

    def to_json(self) -> dict[str, object]:
        """Return Table 1 (null where a cell was left out), the paper's, and the files."""
        return {
            "table1_rad": [[None if np.isnan(v) else float(v) for v in row] for row in self.table],
            "paper_table1_rad": PAPER_TABLE1.tolist(),
            "q_noise_rad": list(PAPER_Q_NOISE),
            "p_noise_m": list(PAPER_P_NOISE),
            "identifiable": self.identifiable,
            "reasons": list(self.reasons),
            "pool_size": self.pool_size,
            "runs": len(self.runs),
            "failed_runs": sum(1 for r in self.runs if r.error),
            "probe_s": self.probe_s,
            "study_s": self.study_s,
            "files": [str(f) for f in self.files],
        }


def run(
    setup_path: Path | None,
    output_dir: Path,
    *,
    seed: int = 2012,
    quick: bool = False,
    true_offsets: np.ndarray = DEFAULT_TRUE_OFFSETS,
    progress: Callable[[int, int], None] | None = None,
    probe_progress: Callable[[ProbingProgress], None] | None = None,
) -> StudyOutcome:
    """Run the study on the emulated cell of ``setup_path`` (default: the paper's cell).

    ``probe_progress`` is called after each pose while the pool is probed,
    ``progress(done, total)`` after each calibration of the grid.
    The files are written only at the end; an interruption while writing
    removes those already written, so no partial set is left.
    """
    setup: CellSetup = (
        parse_setup(read_toml(PAPER_CELL), "<paper cell>")
        if setup_path is None
        else load_setup(setup_path)
    )
    try:
        output_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(output_dir, f"cannot create the output folder: {exc.strerror}") from exc
    # Three streams from the one seed: the emulator's own draws (contact
    # noise, how many it takes) must not move the pool's poses or the
    # study's noise and sub-samples, or any change in the emulator would
    # change every figure of the study.
    emulator_rng, poses_rng, study_rng = (
        np.random.default_rng(stream) for stream in np.random.SeedSequence(seed).spawn(3)
    )
    pool_size = 80 if quick else 300
    sizes = (20, 40, 70, 80) if quick else tuple(range(10, 301, 10))
    q_noises = PAPER_Q_NOISE[:1] if quick else PAPER_Q_NOISE
    p_noises = PAPER_P_NOISE[1:2] if quick else PAPER_P_NOISE
    runs_per = 3 if quick else 10

    start = time.perf_counter()
    emulator = Emulator(
        setup, np.asarray(true_offsets, float), emulator_rng, emulator_config(setup)
    )
    poses = sample_contact_poses(setup, pool_size, poses_rng)
    probed = probe_contacts(emulator, setup, poses, progress=probe_progress)
    pool = probed.to_samples()
    probe_s = time.perf_counter() - start

    start = time.perf_counter()
    runs = run_study(
        setup,
        pool,
        emulator.true_offsets(),
        study_rng,
        sizes=tuple(s for s in sizes if s <= len(pool)),
        q_noises=q_noises,
        p_noises=p_noises,
        runs=runs_per,
        progress=progress,
    )
    study_s = time.perf_counter() - start
    table = table1(runs)  # the paper's full grid; NaN where --quick left a cell out
    whole = solve(setup, pool)  # on the whole pool: which offsets the cell can identify, why
    files = _write_outputs(output_dir, runs)
    return StudyOutcome(
        runs=runs,
        table=table,
        identifiable=int(whole.identifiable.sum()),
        reasons=whole.reasons,
        pool_size=len(pool),
        probe_s=probe_s,
        study_s=study_s,
        files=files,
    )


def _write_outputs(output_dir: Path, runs: list[Run]) -> tuple[Path, ...]:
    """Write the runs CSV and the figures, all or none; return their paths.

    A runs file without its figures, or beside another run's figures, would
    pass for a finished study.
    """
    outputs: dict[Path, str | bytes] = {output_dir / "study_runs.csv": _runs_csv(runs)}
    outputs.update(_figures(output_dir, runs))
    write_all(outputs)
    return tuple(outputs)


def _runs_csv(runs: list[Run]) -> str:
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(Run.__dataclass_fields__))
    writer.writeheader()
    for r in runs:
        writer.writerow(asdict(r))
    return text.getvalue()


def _png(fig: Figure) -> bytes:
    png = io.BytesIO()
    fig.savefig(png, dpi=120)
    return png.getvalue()


def _figures(output_dir: Path, runs: list[Run]) -> dict[Path, bytes]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dq, dp = FIGURE_NOISE
    picked = [r for r in runs if r.q_noise == dq and r.p_noise == dp]
    if not picked:
        return {}
    sizes = np.array(sorted({r.size for r in picked}))
    sv = [
        np.array([r.min_singular_value for r in picked if r.size == s and not r.error])
        for s in sizes
    ]
    title = f"dq = {dq} rad, dp = {dp} m (uniform)"

    fig, ax = plt.subplots(figsize=(6, 4))
    for s, values in zip(sizes, sv, strict=True):
        ax.scatter(np.full(len(values), s), values, s=6, color="0.6")
    ax.errorbar(
        sizes, [v.mean() for v in sv], yerr=[v.std() for v in sv], color="red", label="mean and std"
    )
    ax.set_xlabel("sample size [contacts]")
    ax.set_ylabel("minimum singular value O3 [m/rad]")
    ax.set_title(f"Figure 2a: observability vs sample size\n{title}")
    ax.legend()
    fig.tight_layout()
    fig2a = output_dir / "figure2a_observability.png"
    figures = {fig2a: _png(fig)}
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    picked = [r for r in picked if not r.error]
    o3 = np.array([r.min_singular_value for r in picked])
    ax.scatter(o3, [r.rms_error_rad for r in picked], s=6, label="calibrations")
    order = np.argsort(o3)
    ax.plot(
        o3[order],
        np.array([r.predicted_rms_rad for r in picked])[order],
        color="red",
        label="predicted by the linearised covariance",
    )
    ax.set_xlabel("minimum singular value O3 [m/rad]")
    ax.set_ylabel("RMS offset error [rad]")
    ax.set_yscale("log")
    ax.set_title(f"Figure 2b: error vs observability\n{title}")
    ax.legend()
    fig.tight_layout()
    fig2b = output_dir / "figure2b_error.png"
    figures[fig2b] = _png(fig)
    plt.close(fig)
    return figures
