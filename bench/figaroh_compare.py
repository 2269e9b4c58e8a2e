"""FIGAROH's full geometric calibration beside zerocal's, on the same emulated contacts.

FIGAROH (``pip install figaroh``; Thanh Nguyen, LAAS-CNRS) identifies a
URDF arm's geometric parameters from *marker measurements*: positions (or
poses) of a point on the tool, measured in a world frame by a motion-capture
system, a camera or a laser tracker (``BaseCalibration``, a YAML config and
a CSV of joint readings and marker columns ``x1, y1, z1, ...``). It has no
plane-contact measurement of its own: a plate contact gives one scalar (the
probe centre's signed distance to a known plane), not a marker position. Its
extension point is the robot subclass's ``cost_function(var)``, which may
return any residual vector computed with ``calc_updated_fkm`` (the marker
positions under the parameters ``var``), so the comparison runs three ways
on the contacts zerocal probed (one probing run, :func:`probe_sim`):

* zerocal: ``solve_model`` at ``auto`` and at ``geometric`` on the contacts;
* FIGAROH, plane contacts: ``full_params`` (6 per joint placement) with its
  tool point (``pEEx/y/z``) estimated and the base frame known (the plates
  are given in it), the residual of each contact ``n . p - h`` divided by
  the contact noise, through a ``cost_function`` of ours. Its parameter
  selection (``structural``: QR on the position regressor) does not know the
  measurement is a plane, so it keeps parameters the plates cannot see; its
  ``map`` estimation (a prior per parameter group) is run as well;
* FIGAROH, tracker positions (what it takes natively): the true probe
  centre at the same joint readings (the emulator's truth, unloaded) plus
  Gaussian noise of ``--tracker-noise`` per axis, base frame and tool point
  estimated, its default ``structural`` selection and outlier loop. This is
  a richer measurement than a plate contact (three coordinates instead of
  one, scale included): not a like-for-like comparison, the ceiling of a
  tracker-based calibration at the same poses.

Each identified model is scored like ``bench/realistic.py``: TCP RMS against
the emulator's truth over the 300 working-volume configurations and over 300
candidate contact poses of the plates (the task region). Setups with
estimated plates (``examples/cell_gauge.toml``) are refused: FIGAROH's
model has no plane parameters.

FIGAROH is not a dependency of zerocal. Without it the script says how to get
it and exits 2; ``--install`` runs ``pip install figaroh`` into this
interpreter's environment first (it brings meshcat, ndcurves, picos, rospkg,
numdifftools and pandas with it; its ``pin<5`` and ndcurves' cmeel-boost 1.90
match the ``pin`` 4.1 zerocal has, but that install into the project's venv
was not tried). Checked with figaroh 1.0.2 installed outside the venv
(``pip install --target DIR``, run with ``PYTHONPATH=DIR``).

    .venv/bin/python -m bench.figaroh_compare [--install] [--setup FILE] [-n 60] [--seeds 1]
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
DEFAULT_SETUP = EXAMPLES / "cell_three_plates.toml"
WORKSPACE = 300
TASK_REGION = 300
TASK_SEED = 10_000  # as bench/realistic.py
HOW_TO_GET = (
    "FIGAROH is not installed. Get it with `.venv/bin/pip install figaroh` "
    "(PyPI; checked with 1.0.2), or run this script with --install, which does that."
)


def ensure_figaroh(install: bool) -> None:
    """Return when FIGAROH imports; install it if asked, else print how and exit 2."""
    if importlib.util.find_spec("figaroh") is not None:
        return
    if not install:
        print(HOW_TO_GET, file=sys.stderr)
        raise SystemExit(2)
    subprocess.run([sys.executable, "-m", "pip", "install", "figaroh"], check=True)
    importlib.invalidate_caches()
    if importlib.util.find_spec("figaroh") is None:
        print("pip install figaroh finished but figaroh does not import", file=sys.stderr)
        raise SystemExit(2)


def _config_yaml(
    robot_name: str,
    joints: tuple[str, ...],
    data_file: Path,
    n: int,
    *,
    outlier_threshold: str,
    estimation: str,
    noise_std: str,
) -> str:
    """Return FIGAROH's unified calibration config: full_params, one position marker.

    ``outlier_threshold`` [m], ``noise_std`` (of the cost function's rows) as
    YAML scalars, ``null`` for none / estimated; ``estimation`` its method.
    """
    joint_list = ", ".join(joints)
    return f"""\
robot:
  name: {robot_name}
  properties:
    joints:
      active_joints: [{joint_list}]
tasks:
  calibration:
    type: kinematic_calibration
    kinematics:
      base_frame: universe
      tool_frame: tcp
    measurements:
      markers:
        - ref_joint: {joints[-1]}
          measurable_dof: [true, true, true, false, false, false]
    parameters:
      calibration_level: full_params
      include_non_geometric: false
      regularization_coefficient: 0.0
      outlier_threshold: {outlier_threshold}
      estimation: {{method: {estimation}, noise_std: {noise_std}}}
    data:
      source_file: {data_file}
      number_of_samples: {n}
"""


@dataclass(frozen=True, kw_only=True)
class FigarohFit:
    """A FIGAROH calibration: its parameter names, values and what scoring needs."""

    name: str
    calibrator: Any
    var: np.ndarray
    seconds: float
    success: bool

    def tcp(self, q: np.ndarray) -> np.ndarray:
        """Return the identified model's TCP (k, 3) [m] at readings ``q`` (k, 6) [rad]."""
        from figaroh.calibration.calibration_tools import calc_updated_fkm

        cal = self.calibrator
        config = dict(cal.calib_config, NbSample=len(q))
        flat = calc_updated_fkm(cal.model, cal.data, self.var, np.asarray(q, float), config)
        return flat.reshape(3, len(q)).T


def figaroh_fit(
    name: str,
    setup: Any,
    q_read: np.ndarray,
    marker_positions: np.ndarray,
    workdir: Path,
    *,
    known_baseframe: bool,
    planes: tuple[np.ndarray, np.ndarray, float] | None = None,
    estimation: str = "structural",
    tracker_noise: float = 1e-5,
) -> FigarohFit:
    """Run FIGAROH's full_params calibration on ``q_read`` (n, 6) [rad].

    ``marker_positions`` (n, 3) [m] are what its data file carries: the
    tracker's measurements, or (with ``planes``) placeholders its loader
    needs, which the plane cost function never reads. ``planes``: the normal
    (n, 3) and plane height (n,) [m] of each contact's plate, and the contact
    noise std [m].
    """
    import pinocchio as pin
    from figaroh.calibration.base_calibration import BaseCalibration
    from figaroh.calibration.calibration_tools import calc_updated_fkm

    model = setup.robot.pinocchio_model(setup.probe.tcp_in_flange)
    robot = SimpleNamespace(model=model, data=model.createData(), q0=pin.neutral(model))
    joints = tuple(setup.robot.joint_names)
    data_file = workdir / f"{name}.csv"
    header = ["x1", "y1", "z1", *joints]
    rows = np.hstack([marker_positions, q_read])
    np.savetxt(data_file, rows, delimiter=",", header=",".join(header), comments="")
    # Plane rows are whitened (noise std 1) and have no position to call an outlier.
    text = _config_yaml(
        model.name or "arm",
        joints,
        data_file,
        len(q_read),
        outlier_threshold="null" if planes is not None else "0.05",
        estimation=estimation,
        noise_std="1.0" if planes is not None else "null",
    )
    config_file = workdir / f"{name}.yaml"
    config_file.write_text(text)

    class Calibration(BaseCalibration):
        """FIGAROH's calibration of the emulated arm with our residuals."""

        def load_param(self, config_file: str, setting_type: str = "calibration") -> None:
            super().load_param(config_file, setting_type)
            self.calib_config["known_baseframe"] = known_baseframe
            self.calib_config["known_tipframe"] = False  # the tool point pEEx/y/z estimated

        def cost_function(self, var: np.ndarray) -> np.ndarray:
            n = self.calib_config["NbSample"]
            flat = calc_updated_fkm(self.model, self.data, var, self.q_measured, self.calib_config)
            if planes is None:  # tracker positions, whitened
                return (flat - self.PEE_measured) / tracker_noise
            normals, heights, p_std = planes
            tcp = flat.reshape(3, n).T
            return (np.sum(normals * tcp, axis=1) - heights) / p_std

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        calibrator = Calibration(robot, str(config_file))
        calibrator.initialize()
        start = time.perf_counter()
        result, _ = calibrator.solve_optimisation(method="lm", max_iterations=3)
        seconds = time.perf_counter() - start
    return FigarohFit(
        name=name,
        calibrator=calibrator,
        var=np.asarray(result.x, float),
        seconds=seconds,
        success=bool(result.success),
    )


def _rms(error: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def compare(setup_path: Path, n: int, seed: int, tracker_noise: float) -> list[str]:
    """Return the comparison's lines for one probing run of ``n`` contacts at ``seed``."""
    from calibration.design.advise import workspace_configurations
    from calibration.design.design import candidate_pool
    from service.commands.cell import probe_sim

    probed = probe_sim(setup_path, n=n, seed=seed)
    setup, emulator = probed.setup, probed.emulator
    if any(plate.estimate for plate in setup.plates):
        raise SystemExit(
            f"{setup_path}: estimated plates; FIGAROH's model has no plane parameters to "
            "estimate them with, so there is nothing to compare on this setup"
        )
    samples = probed.result.to_samples()
    workspace = workspace_configurations(setup.robot, WORKSPACE, np.random.default_rng(seed + 1))
    task = candidate_pool(setup, TASK_REGION, np.random.default_rng(TASK_SEED + seed)).q
    lines = [
        f"{setup_path.name}, seed {seed}, {len(samples)} contacts "
        f"({len(probed.result.failures)} poses failed); TCP RMS [mm] over {WORKSPACE} "
        f"working-volume configurations (vol) and {TASK_REGION} contact poses of the plates (task)"
    ]
    row = "{:44s} {:>9s} {:>9s} {:>10s}  {}"
    lines.append(row.format("model", "vol", "task", "solve", "notes"))
    lines.append(
        row.format(
            "nominal (before)",
            f"{emulator.true_tcp_error(np.zeros(6), workspace) * 1e3:.4f}",
            f"{emulator.true_tcp_error(np.zeros(6), task) * 1e3:.4f}",
            "",
            "",
        )
    )
    lines += _zerocal_rows(row, setup, samples, emulator, workspace, task)
    lines += _figaroh_rows(row, setup, samples, emulator, workspace, task, seed, tracker_noise)
    return lines


def _zerocal_rows(row, setup, samples, emulator, workspace, task) -> list[str]:
    """Return zerocal's rows: the offsets, auto and the geometric level on the plane contacts."""
    from calibration.identify.kinematic import solve_model
    from service.commands.cell import EMULATED_NOISE, model_tcp_error

    lines: list[str] = []
    for model in ("offsets", "auto", "geometric"):
        start = time.perf_counter()
        result = solve_model(setup, samples, model=model, noise=EMULATED_NOISE)
        seconds = time.perf_counter() - start
        level = result.model.level if result.model is not None else model
        predicted = result.model.tcp_error_predicted_m * 1e3 if result.model is not None else 0
        lines.append(
            row.format(
                f"zerocal {model} (plane contacts)",
                f"{model_tcp_error(emulator, result, workspace) * 1e3:.4f}",
                f"{model_tcp_error(emulator, result, task) * 1e3:.4f}",
                f"{seconds * 1e3:.0f} ms",
                f"level {level}, verdict {'ok' if result.verdict.ok else 'NOT ok'}, "
                f"predicted {predicted:.4f} mm",
            )
        )
    return lines


def _figaroh_rows(row, setup, samples, emulator, workspace, task, seed, tracker_noise) -> list[str]:
    """Return FIGAROH's rows: full_params on the plane contacts, and on tracker positions."""
    from calibration.models.kinematics import tcp_positions
    from service.commands.cell import EMULATED_NOISE

    lines: list[str] = []
    q_read = samples.q_read
    normals = np.array([p.normal for p in setup.plates])[samples.plate_index]
    heights = np.array([p.plane_height(setup.probe.radius) for p in setup.plates])
    heights = heights[samples.plate_index]
    placeholders = tcp_positions(setup.robot, q_read, setup.probe.tcp_in_flange)
    rng = np.random.default_rng(seed + 7)
    tracker = emulator.true_tcp(q_read) + rng.normal(0.0, tracker_noise, (len(q_read), 3))
    with tempfile.TemporaryDirectory() as tmp:
        runs: list[tuple[str, dict[str, Any], np.ndarray]] = [
            (
                "FIGAROH full_params, planes, structural",
                dict(
                    known_baseframe=True,
                    planes=(normals, heights, EMULATED_NOISE.p_std),
                    estimation="structural",
                ),
                placeholders,
            ),
            (
                "FIGAROH full_params, planes, map prior",
                dict(
                    known_baseframe=True,
                    planes=(normals, heights, EMULATED_NOISE.p_std),
                    estimation="map",
                ),
                placeholders,
            ),
            (
                f"FIGAROH full_params, tracker {tracker_noise * 1e6:g} um",
                dict(known_baseframe=False, tracker_noise=tracker_noise),
                tracker,
            ),
        ]
        for index, (name, options, markers) in enumerate(runs):
            try:
                fit = figaroh_fit(f"run{index}", setup, q_read, markers, Path(tmp), **options)
            except Exception as error:  # FIGAROH's own failure, reported as a row
                lines.append(
                    row.format(name, "-", "-", "", f"failed: {type(error).__name__}: {error}")
                )
                continue
            names = fit.calibrator.calib_config["param_name"]
            lines.append(
                row.format(
                    name,
                    f"{_rms(emulator.true_tcp(workspace) - fit.tcp(workspace)) * 1e3:.4f}",
                    f"{_rms(emulator.true_tcp(task) - fit.tcp(task)) * 1e3:.4f}",
                    f"{fit.seconds * 1e3:.0f} ms",
                    f"{len(names)} parameters, converged {fit.success}",
                )
            )
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--install", action="store_true", help="pip install figaroh if missing")
    parser.add_argument("--setup", type=Path, default=DEFAULT_SETUP, help="cell setup TOML")
    parser.add_argument("-n", type=int, default=60, help="contacts (designed poses)")
    parser.add_argument("--seeds", type=int, default=1, help="runs (seeds 0..N-1)")
    parser.add_argument(
        "--tracker-noise", type=float, default=1e-5, help="tracker noise std per axis [m]"
    )
    args = parser.parse_args(argv)
    ensure_figaroh(args.install)
    logging.getLogger("figaroh").setLevel(logging.ERROR)
    logging.getLogger("calibration").setLevel(logging.ERROR)
    for seed in range(args.seeds):
        for line in compare(args.setup, args.n, seed, args.tracker_noise):
            print(line, flush=True)
        print()


if __name__ == "__main__":
    main()
