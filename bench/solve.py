"""Time one full solve against a plain baseline measured in the same run.

zerocal: ``calibration.identify.solver.solve`` (robust phase, inlier re-fit, covariance,
observability) on the batched kernel. Baseline: scipy ``least_squares`` over a
per-sample Pinocchio loop for the residuals and the Jacobian (offsets only, no
robust loss, no diagnostics), which is what a straightforward implementation
of the paper looks like. Figures: medians over rounds in ms, the two timed
alternately round by round; the speed-up is the median of the per-round
ratios.

Then the full model (issue 22): 100 synthetic contacts on
``examples/cell_three_plates.toml`` from the arm its ``[sim]`` hides (the
hidden offsets plus its ``frame_errors`` on all seven placements, Gaussian
noise of the setup's ``[noise]``), solved on the nominal arm with that noise.
Timed alternately round by round, one run each per round: the geometric
level's MAP solve alone (``calibration.identify.full_model.fit_level``), the
whole geometric solve as ``zerocal solve --model geometric`` runs it
(``calibration.identify.kinematic.solve_model(model="geometric")``: the
offsets solve it starts from, the MAP solve, the identified set, the
predicted TCP error and the verdict) and, the baseline of the ratios, the
offsets solve of the same contacts (``solve_model(model="offsets")``). The
BLAS thread settings are printed: the solve's matrices are small, so threads
may cost more than they give on a loaded machine; run it once more with
``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1`` to see. Target: a full-model
solve of 100 contacts under 10 ms.

    .venv/bin/python bench/solve.py
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares

from calibration.design.synthetic import synthesize
from calibration.identify.full_model import fit_level
from calibration.identify.kinematic import solve_model
from calibration.identify.levels import level
from calibration.identify.noise import NoiseModel
from calibration.identify.solver import solve
from calibration.io.setup import load_setup
from calibration.models.frames import with_frame_errors

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
SETUP = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
THREE_PLATES = SETUP.with_name("cell_three_plates.toml")
FULL_MODEL_CONTACTS = 100
FULL_MODEL_ROUNDS = 30
FULL_MODEL_TARGET_MS = 10.0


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
    print()
    full_model_times()


def threads_line():
    """Return the BLAS thread settings of this process, in words."""
    settings = ", ".join(
        f"{name}={os.environ.get(name, 'unset')}"
        for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    )
    return f"threads: {settings}; {os.cpu_count()} CPUs"


def full_model_times(rounds=FULL_MODEL_ROUNDS):
    """Print the median times of the geometric solve and the offsets solve of the same contacts."""
    setup = load_setup(THREE_PLATES)
    # Run as a file, bench/sim.py shadows the sim package (and service.commands.cell,
    # which imports it): the hidden frame errors are read from the raw [sim] table
    # (the setup has no link_errors) and the noise from [noise], as
    # service.commands.cell.setup_noise does and sim.mjcf.true_model applies them.
    true_arm = with_frame_errors(setup.robot, np.array(setup.sim_table["frame_errors"], float))
    assert setup.noise is not None  # the example declares it
    noise = NoiseModel(q_std=setup.noise.q_std, p_std=setup.noise.p_std)
    samples, _ = synthesize(
        replace(setup, robot=true_arm),
        FULL_MODEL_CONTACTS,
        TRUE,
        np.random.default_rng(FULL_MODEL_CONTACTS),
        q_noise=noise.q_std,
        p_noise=noise.p_std,
        noise="gauss",
    )
    geometric_level = level(setup.robot, "geometric")
    runs = {
        "fit_level": lambda: fit_level(
            setup, samples, geometric_level, noise=noise, start_offsets=np.zeros(6)
        ),
        "geometric": lambda: solve_model(setup, samples, model="geometric", noise=noise),
        "offsets": lambda: solve_model(setup, samples, model="offsets", noise=noise),
    }
    for run in runs.values():  # warm up: imports, caches
        run()
    times = {name: [] for name in runs}
    for _ in range(rounds):  # alternately, so that all see the same machine state
        for name, run in runs.items():
            start = time.perf_counter()
            run()
            times[name].append(time.perf_counter() - start)
    ms = {name: 1e3 * np.array(t) for name, t in times.items()}
    result = runs["geometric"]()
    print(
        f"full model, {len(samples)} synthetic contacts on {THREE_PLATES.name} (the hidden "
        f"offsets and frame errors, noise q_std {noise.q_std:g} rad, p_std {noise.p_std:g} m), "
        f"median of {rounds} alternate rounds; {threads_line()}"
    )
    print(f"{'solve':<44} {'median ms':>9} {'min ms':>7} {'/ offsets':>9}")
    labels = {
        "fit_level": "geometric MAP solve (full_model.fit_level)",
        "geometric": 'solve_model(model="geometric")',
        "offsets": 'solve_model(model="offsets") (baseline)',
    }
    for name, label in labels.items():
        ratio = np.median(ms[name] / ms["offsets"])
        print(f"{label:<44} {np.median(ms[name]):>9.2f} {ms[name].min():>7.2f} {ratio:>8.1f}x")
    assert result.model is not None  # solve_model always sets it
    print(
        f"(geometric: {len(result.model.identified)} parameters identified, verdict "
        f"{'ok' if result.verdict.ok else 'NOT ok'}, predicted TCP error "
        f"{result.model.tcp_error_predicted_m * 1e3:.3f} mm)"
    )
    median = float(np.median(ms["geometric"]))
    print(
        f"target: a full-model solve of {FULL_MODEL_CONTACTS} contacts under "
        f"{FULL_MODEL_TARGET_MS:g} ms: {'MET' if median < FULL_MODEL_TARGET_MS else 'MISSED'} "
        f'(solve_model(model="geometric") {median:.2f} ms)'
    )


if __name__ == "__main__":
    main()
