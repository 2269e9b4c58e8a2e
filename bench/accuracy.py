"""Accuracy figures of the solver on the example cell (seeded, printed, no assertions).

1. Noise: 100 random contacts, uniform +-0.0005 rad / +-0.001 m, 50 trials with
   the poses fixed: empirical RMS offset error against the linearised
   prediction, and the reported std against the spread of the trials.
2. False contacts: 6 of 100 contacts registered 4-10 mm early, 20 seeds: RMS
   error of the robust solve and of plain least squares against the clean solve.

    .venv/bin/python bench/accuracy.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration.design.sampler import contacts_from_poses, lift_off_planes, sample_contact_poses
from calibration.identify.noise import NoiseModel
from calibration.identify.observability import predicted_covariance
from calibration.identify.solver import SolveOptions, solve
from calibration.io.samples import ContactSamples
from calibration.io.setup import load_setup

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
SETUP = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
Q, P = 0.0005, 0.001


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def noise_study(setup, noise):
    poses = sample_contact_poses(setup, 100, np.random.default_rng(2012))
    rng = np.random.default_rng(7)
    est, std = [], []
    for _ in range(50):
        samples = contacts_from_poses(setup, poses, TRUE, rng, q_noise=Q, p_noise=P)
        result = solve(setup, samples, noise=noise)
        est.append(result.offsets)
        std.append(result.std)
    est, std = np.array(est), np.array(std)
    cov, _ = predicted_covariance(setup, poses.q, poses.plate_index, noise)
    print("1. noise, 100 random contacts, 50 trials")
    print(
        f"   RMS offset error {rms(est - TRUE):.5f} rad, predicted {np.sqrt(np.trace(cov) / 6):.5f}"
        f" rad, ratio {rms(est - TRUE) / np.sqrt(np.trace(cov) / 6):.3f}"
    )
    spread = np.sqrt(np.mean((est - TRUE) ** 2, axis=0))
    reported = np.sqrt(np.mean(std**2, axis=0))
    print("   reported std / spread per joint: " + " ".join(f"{r:.2f}" for r in reported / spread))


def outlier_study(setup, noise):
    errors = {"clean": [], "robust": [], "plain LS": []}
    found = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        poses = sample_contact_poses(setup, 100, rng)
        clean = contacts_from_poses(setup, poses, TRUE, rng, q_noise=Q, p_noise=P)
        bad = rng.choice(100, 6, replace=False)
        early = np.zeros(100)
        early[bad] = rng.uniform(0.004, 0.010, 6)
        q_read = clean.q_read + lift_off_planes(setup, poses, early) - poses.q
        corrupted = ContactSamples(plate_index=clean.plate_index, q_read=q_read)
        robust = solve(setup, corrupted, noise=noise)
        found += len(set(bad.tolist()) & set(robust.outliers.tolist()))
        errors["clean"].append(solve(setup, clean, noise=noise).offsets - TRUE)
        errors["robust"].append(robust.offsets - TRUE)
        plain = solve(setup, corrupted, noise=noise, options=SolveOptions(loss="linear"))
        errors["plain LS"].append(plain.offsets - TRUE)
    base = rms(errors["clean"])
    print("2. 6 false contacts (4-10 mm early) among 100, 20 seeds")
    for name, err in errors.items():
        print(f"   {name:>8}: RMS offset error {rms(err):.5f} rad ({rms(err) / base:.2f}x clean)")
    print(f"   false contacts flagged: {found} of 120")


def main():
    setup = load_setup(SETUP)
    noise = NoiseModel.uniform(Q, P)
    noise_study(setup, noise)
    outlier_study(setup, noise)


if __name__ == "__main__":
    main()
