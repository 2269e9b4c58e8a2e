"""Chosen poses against random ones at the paper's realistic noise (seeded, printed).

On the example cell, uniform noise +-0.0005 rad on every joint reading and
+-0.001 m along the plate normal (Lind's realistic case). Each repetition
draws a new candidate pool (for the design), new random poses (for the
baseline) and new noise; the figure is the RMS offset error over all
repetitions and joints, with the spread of the per-repetition RMS.
Targets: 30 chosen <= 100 random; 100 chosen <= 0.6 x 100 random; 30 poses
chosen from 5,000 candidates in under 2 s.

    .venv/bin/python bench/design.py [--reps 20]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from calibration.design import select
from calibration.sampler import contacts_from_poses, sample_contact_poses
from calibration.setup import load_setup
from calibration.solver import NoiseModel, solve

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
SETUP = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
Q, P = 0.0005, 0.001


def error(setup, poses, rng, noise):
    samples = contacts_from_poses(setup, poses, TRUE, rng, q_noise=Q, p_noise=P)
    return solve(setup, samples, noise=noise).offsets - TRUE


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--reps", type=int, default=20)
    args = parser.parse_args()
    setup = load_setup(SETUP)
    noise = NoiseModel.uniform(Q, P)
    errors = {"random 30": [], "random 100": [], "chosen 30": [], "chosen 100": []}
    for rep in range(args.reps):
        rng = np.random.default_rng(1000 + rep)
        pool = sample_contact_poses(setup, 2000, rng)
        for n in (30, 100):
            random = sample_contact_poses(setup, n, rng)
            errors[f"random {n}"].append(error(setup, random, rng, noise))
            chosen = select(setup, pool, n, q_std=noise.q_std, p_std=noise.p_std).poses
            errors[f"chosen {n}"].append(error(setup, chosen, rng, noise))
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errors.items()}
    print(f"{args.reps} repetitions, uniform noise +-{Q} rad / +-{P} m, example cell")
    print(f"{'poses':>11} {'RMS error rad':>14} {'per-rep RMS: median':>20} {'[10%, 90%]':>20}")
    for name, values in errors.items():
        per_rep = np.sqrt(np.mean(np.square(values), axis=1))
        lo, med, hi = np.percentile(per_rep, [10, 50, 90])
        print(f"{name:>11} {rms[name]:>14.5f} {med:>20.5f} {f'[{lo:.5f}, {hi:.5f}]':>20}")
    print(f"30 chosen / 100 random: {rms['chosen 30'] / rms['random 100']:.2f} (target <= 1)")
    print(f"100 chosen / 100 random: {rms['chosen 100'] / rms['random 100']:.2f} (target <= 0.6)")

    candidates = sample_contact_poses(setup, 5000, np.random.default_rng(5))
    for criterion in ("A", "D", "E"):
        start = time.perf_counter()
        select(setup, candidates, 30, criterion=criterion)
        print(
            f"select 30 of 5000 ({criterion}): {time.perf_counter() - start:.3f} s (target < 2 s)"
        )


if __name__ == "__main__":
    main()
