"""The cell commands: ``zerocal probe`` and ``zerocal calibrate`` on the MuJoCo emulated cell.

The emulator carries hidden true offsets; the calibration never reads them.
They are used here only afterwards, to print the truth beside the estimate and
the TCP error over the workspace before and after (what a real cell cannot
tell you).

A run that a robot error aborts (protective stop, lost connection, unstable
simulation) raises that error and writes nothing; a run in which every pose
failed raises the failures' own error. Neither is re-wrapped here, so the
caller sees the type that says what happened.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from calibration.design.advise import workspace_configurations
from calibration.design.design import Criterion, candidate_pool, select
from calibration.design.sampler import ContactPoses, poses_from_joints, sample_contact_poses
from calibration.errors import InputError
from calibration.identify.kinematic import solve_model
from calibration.identify.levels import Prior, design_level
from calibration.identify.noise import declared_noise
from calibration.identify.solver import CalibrationResult, NoiseModel
from calibration.identify.verdict import MAX_TCP_ERROR_M
from calibration.io.atomic import check_outputs
from calibration.io.samples import load_poses, write_samples
from calibration.io.setup import CellSetup, load_setup
from calibration.models.frames import with_frame_errors
from calibration.models.kinematics import tcp_positions
from calibration.probing.procedure import probe_contacts
from calibration.probing.result import ProbingProgress, ProbingResult
from service.commands.cell_defaults import TRUE_OFFSETS_RAD
from sim.config import drift_config, emulator_config
from sim.emulator import HOME, Emulator, EmulatorConfig

# What the emulated cell hides unless told otherwise [rad] (service.commands.cell_defaults).
DEFAULT_TRUE_OFFSETS = np.array(TRUE_OFFSETS_RAD)
# Noise model of the emulated contacts for the solver's weights: encoder noise
# and the contact position error of a slow stiff approach (ECOSYSTEM.md).
EMULATED_NOISE = NoiseModel(q_std=1.2e-5, p_std=5e-6)


@dataclass(frozen=True, eq=False, kw_only=True)
class ProbeOutcome:
    """What ``zerocal probe`` produced; ``output`` is the contacts file written, if any."""

    setup: CellSetup
    poses: ContactPoses
    result: ProbingResult
    emulator: Emulator
    wall_s: float
    cpu_s: float
    output: Path | None = None
    # Candidate (design) or random poses skipped as unreachable, in words ("" when none).
    skipped_summary: str = ""

    def to_json(self) -> dict[str, object]:
        """Return the contacts recorded, the poses that failed and why, and the times."""
        result = self.result
        return {
            "output": None if self.output is None else str(self.output),
            "contacts": len(result),
            "failed_poses": [
                {"pose": f.pose_index, "error": type(f.error).__name__, "detail": str(f.error)}
                for f in result.failures
            ],
            "cell_time_s": float(np.nansum(result.cell_time)) if len(result) else 0.0,
            "wall_s": self.wall_s,
            "skipped_poses": self.poses.n_skipped,
        }


@dataclass(frozen=True, eq=False, kw_only=True)
class CalibrateOutcome:
    """What ``zerocal calibrate`` produced."""

    probe: ProbeOutcome
    calibration: CalibrationResult
    true_offsets: np.ndarray
    tcp_error_before_m: float
    tcp_error_after_m: float

    def to_json(self) -> dict[str, object]:
        """Return the solve object plus the emulator's verification figures."""
        out = self.calibration.to_json()
        out.update(
            true_offsets=self.true_offsets.tolist(),
            tcp_error_before_mm=self.tcp_error_before_m * 1e3,
            tcp_error_after_mm=self.tcp_error_after_m * 1e3,
            contacts=len(self.probe.result),
            failed_poses=[f.pose_index for f in self.probe.result.failures],
            skipped_poses=self.probe.poses.n_skipped,
            cell_time_s=float(np.nansum(self.probe.result.cell_time)),
        )
        return out


def setup_noise(setup: CellSetup) -> NoiseModel:
    """Return the noise model the setup declares (``[noise]``), else the emulated cell's."""
    return declared_noise(setup) or EMULATED_NOISE


def model_tcp_error(emulator: Emulator, result: CalibrationResult, q_read: np.ndarray) -> float:
    """Return the RMS distance [m] between the identified model and the truth at ``q_read``.

    The identified model: the setup's nominal arm with the result's placement
    errors (none at level offsets), at the readings plus its offsets.
    """
    setup = emulator.setup
    robot = setup.robot
    if result.model is not None:
        robot = with_frame_errors(robot, result.model.frame_errors)
    model = tcp_positions(robot, q_read + result.offsets, setup.probe.tcp_in_flange)
    error = emulator.true_tcp(q_read) - model
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def plan_poses(
    setup: CellSetup,
    n: int,
    rng: np.random.Generator,
    *,
    poses_path: Path | None = None,
    design: bool = True,
    criterion: Criterion = "A",
    pool: int = 2000,
    q_start: np.ndarray | None = None,
    model: str = "offsets",
) -> tuple[ContactPoses, str]:
    """Return the poses to probe (from a poses CSV, by design, or random) and what was skipped.

    The second value names the candidate or random poses skipped as
    unreachable, per plate and reason ("" when none). ``q_start`` (6,) [rad]
    is where the arm starts, so that the designed route includes the first move.
    ``model``: the level asked of the solve; the design serves
    :func:`calibration.identify.levels.design_level` of it.
    """
    if poses_path is not None:
        plate_index, q = load_poses(poses_path, setup)
        return poses_from_joints(setup, plate_index, q), ""
    if not design:
        poses = sample_contact_poses(setup, n, rng)
        return poses, poses.skipped_summary()
    candidates = candidate_pool(setup, max(pool, n), rng)
    chosen = select(
        setup,
        candidates,
        n,
        criterion=criterion,
        q_std=setup_noise(setup).q_std,
        p_std=setup_noise(setup).p_std,
        q_start=q_start,
        level=design_level(setup.robot, model, Prior.of_setup(setup)),
    ).poses
    return chosen, candidates.skipped_summary()


def probe_sim(
    setup_path: Path,
    *,
    n: int = 30,
    seed: int = 0,
    poses_path: Path | None = None,
    design: bool = True,
    true_offsets: np.ndarray = DEFAULT_TRUE_OFFSETS,
    config: EmulatorConfig | None = None,
    output: Path | None = None,
    started_at: datetime | None = None,
    progress: Callable[[ProbingProgress], None] | None = None,
    model: str = "offsets",
) -> ProbeOutcome:
    """Probe the emulated cell at planned poses; write the contacts CSV if asked.

    ``model``: the model level asked of the solve, which the designed poses serve.

    Raises
    ------
    RobotError
        The robot error that aborted the run (nothing is written).
    ProbingError, IKFailed
        The first failure's own error when every pose failed.
    """
    if n < 1:
        raise InputError("-n/--count", f"must be at least 1, got {n}")
    setup = load_setup(setup_path)
    inputs = (setup_path, poses_path, setup.robot.urdf_path)
    if output is not None:  # a bad -o fails now, not after the probing run
        check_outputs([output], inputs=inputs)
    rng = np.random.default_rng(seed)
    poses, skipped = plan_poses(
        setup, n, rng, poses_path=poses_path, design=design, q_start=np.array(HOME), model=model
    )
    # The cell's realism comes from the setup's [sim] table unless given here.
    config = config or emulator_config(setup)
    drift = drift_config(setup, np.asarray(true_offsets, float))
    emulator = Emulator(setup, drift, rng, config)
    wall, cpu = time.perf_counter(), time.process_time()
    result = probe_contacts(emulator, setup, poses, progress=progress)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    result.raise_for_failure()
    if output is not None:
        # Contact times: the robot clock from ``started_at`` (UTC), when given.
        write_samples(output, result.to_samples(started_at), setup, inputs=inputs)
    return ProbeOutcome(
        setup=setup,
        poses=poses,
        result=result,
        emulator=emulator,
        wall_s=wall,
        cpu_s=cpu,
        output=output,
        skipped_summary=skipped,
    )


def calibrate_sim(
    setup_path: Path,
    *,
    n: int = 40,
    seed: int = 0,
    poses_path: Path | None = None,
    design: bool = True,
    true_offsets: np.ndarray = DEFAULT_TRUE_OFFSETS,
    config: EmulatorConfig | None = None,
    model: str = "auto",
    max_tcp_error_m: float = MAX_TCP_ERROR_M,
    progress: Callable[[ProbingProgress], None] | None = None,
) -> CalibrateOutcome:
    """Plan, probe and solve on the emulated cell; compare with the hidden truth.

    ``model``: the level to identify (``calibration.identify.kinematic.MODEL_CHOICES``).
    """
    probed = probe_sim(
        setup_path,
        n=n,
        seed=seed,
        poses_path=poses_path,
        design=design,
        true_offsets=true_offsets,
        config=config,
        progress=progress,
        model=model,
    )
    # Too few contacts for the unknowns: the solve raises InsufficientSamples.
    calibration = solve_model(
        probed.setup,
        probed.result.to_samples(),
        model=model,
        noise=setup_noise(probed.setup),
        max_tcp_error_m=max_tcp_error_m,
    )
    emulator = probed.emulator
    workspace = workspace_configurations(probed.setup.robot, 300, np.random.default_rng(seed + 1))
    before = emulator.true_tcp_error(np.zeros(6), workspace)
    after = model_tcp_error(emulator, calibration, workspace)
    return CalibrateOutcome(
        probe=probed,
        calibration=calibration,
        true_offsets=emulator.true_offsets().copy(),
        tcp_error_before_m=before,
        tcp_error_after_m=after,
    )
