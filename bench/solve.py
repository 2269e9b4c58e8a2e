"""Time one full solve against a plain baseline measured in the same run.

zerocal: ``calibration.identify.solver.solve`` (robust phase, inlier re-fit, covariance,
observability) on the batched kernel. Baseline: scipy ``least_squares`` over a
per-sample Pinocchio loop for the residuals and the Jacobian (offsets only, no
robust loss, no diagnostics), which is what a straightforward implementation
of the paper looks like. Figures: medians over rounds in ms, the two timed
alternately round by round; the speed-up is the median of the per-round
ratios.

    .venv/bin/python bench/solve.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares

from calibration.design.synthetic import synthesize
from calibration.identify.noise import NoiseModel
from calibration.identify.solver import solve
from calibration.io.setup import load_setup

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
SETUP = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"


def baseline(setup, samples):
    """Return offsets by scipy least_squares with a per-sample Pinocchio loop."""
    model = setup.robot.pinocchio_model(setup.probe.tcp_in_flange)
    data = model.createData()
    fid = model.getFrameId("tcp")
    normals = np.array([p.normal for p in setup.plates])[samples.plate_index]
    heights = np.array([p.plane_height(setup.probe.radius) for p in setup.plates])[
        samples.plate_index
    ]

    def residuals(x):
        out = np.empty(len(samples))
        for i, q in enumerate(samples.q_read):
            pin.framesForwardKinematics(model, data, q + x)
            out[i] = normals[i] @ data.oMf[fid].translation - heights[i]
        return out

    def jacobian(x):
        out = np.empty((len(samples), 6))
        for i, q in enumerate(samples.q_read):
            jac = pin.computeFrameJacobian(
                model, data, q + x, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
            out[i] = normals[i] @ jac[:3]
        return out

    return least_squares(residuals, np.zeros(6), jac=jacobian, method="lm").x


def _seconds(func, repeats):
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - start)
    return best


def interleaved(ours, base, rounds=15):
    """Return median times [ms] of both and the median of the per-round ratios.

    The two are timed alternately, so that both see the same machine state;
    each round takes the best of 5 runs of ours and of 2 runs of the baseline.
    """
    t_ours, t_base = [], []
    for _ in range(rounds):
        t_ours.append(_seconds(ours, 5))
        t_base.append(_seconds(base, 2))
    ratio = float(np.median(np.array(t_base) / np.array(t_ours)))
    return 1e3 * float(np.median(t_ours)), 1e3 * float(np.median(t_base)), ratio


def main():
    setup = load_setup(SETUP)
    noise = NoiseModel.uniform(5e-4, 1e-3)
    print(
        f"{'contacts':>8} {'zerocal ms':>11} {'baseline ms':>12} {'speed-up':>9} "
        f"{'max |diff| rad':>15}"
    )
    for n in (100, 300, 1000):
        samples, _ = synthesize(
            setup, n, TRUE, np.random.default_rng(n), q_noise=5e-4, p_noise=1e-3
        )
        ours = solve(
            setup,
            samples,
            noise=noise,
        )
        ref = baseline(setup, samples)
        # Same estimator up to the weights: the unweighted robust solve should agree closely.
        diff = np.max(np.abs(solve(setup, samples).offsets - ref))
        t_ours, t_base, ratio = interleaved(
            lambda s=samples: solve(setup, s, noise=noise), lambda s=samples: baseline(setup, s)
        )
        print(f"{n:>8} {t_ours:>11.2f} {t_base:>12.1f} {ratio:>8.1f}x {diff:>15.2e}")
        del ours
    print("target: 300 contacts under 2 ms and at least 5x faster than the baseline")


if __name__ == "__main__":
    main()
