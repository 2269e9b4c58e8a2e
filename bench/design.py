"""Chosen poses against random ones at the paper's realistic noise (seeded, printed).

On the example cell, uniform noise +-0.0005 rad on every joint reading and
+-0.001 m along the plate normal (Lind's realistic case). Each repetition
draws new random poses (the baseline: the sampler's default 25 deg tool cone),
new candidate pools and new noise. Two designs: "chosen" picks from the
design's own candidate pool (``candidate_pool``: 40 deg cone, the default of
``zerocal plan``); "chosen-25" picks from a pool drawn exactly like the random
poses, which isolates the selection itself. The figure is the RMS offset error
over all repetitions and joints, with the spread of the per-repetition RMS.
Targets: 30 chosen <= 100 random; 100 chosen <= 0.6 x 100 random; 30 poses
chosen from 5,000 candidates in under 2 s. With ``--bounds``, also the time
to sample a pool of MAX_POOL candidates and choose MAX_CONTACTS from it (the
documented bounds of ``zerocal plan``, calibration/design/design.py).

    .venv/bin/python bench/design.py [--reps 20] [--bounds]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from calibration.design.design import MAX_CONTACTS, MAX_POOL, candidate_pool, select
from calibration.design.sampler import contacts_from_poses, sample_contact_poses
from calibration.identify.observability import predicted_covariance
from calibration.identify.solver import NoiseModel, solve
from calibration.io.setup import load_setup

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
SETUP = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
Q, P = 0.0005, 0.001


def error(setup, poses, rng, noise, predicted):
    """Return the offset error of one calibration at ``poses``; note its predicted trace."""
    samples = contacts_from_poses(setup, poses, TRUE, rng, q_noise=Q, p_noise=P)
    cov, _ = predicted_covariance(setup, poses.q, poses.plate_index, noise)
    predicted.append(np.trace(cov) / 6)
    return solve(setup, samples, noise=noise).offsets - TRUE


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--reps", type=int, default=20)
    parser.add_argument("--bounds", action="store_true", help="time the size bounds too")
    args = parser.parse_args()
    setup = load_setup(SETUP)
    noise = NoiseModel.uniform(Q, P)
    names = ("random", "chosen", "chosen-25")
    errors = {f"{name} {n}": [] for n in (30, 100) for name in names}
    predicted = {key: [] for key in errors}
    for rep in range(args.reps):
        rng = np.random.default_rng(1000 + rep)
        pools = {
            "chosen": candidate_pool(setup, 3000, rng),
            "chosen-25": sample_contact_poses(setup, 3000, rng),
        }
        for n in (30, 100):
            random = sample_contact_poses(setup, n, rng)
            key = f"random {n}"
            errors[key].append(error(setup, random, rng, noise, predicted[key]))
            for name, pool in pools.items():
                chosen = select(setup, pool, n, q_std=noise.q_std, p_std=noise.p_std).poses
                key = f"{name} {n}"
                errors[key].append(error(setup, chosen, rng, noise, predicted[key]))
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errors.items()}
    expected = {k: float(np.sqrt(np.mean(v))) for k, v in predicted.items()}
    print(f"{args.reps} repetitions, uniform noise +-{Q} rad / +-{P} m, example cell")
    print(
        f"{'poses':>14} {'RMS error rad':>14} {'predicted':>10} {'per-rep RMS: median':>20} "
        f"{'[10%, 90%]':>20}"
    )
    for name, values in errors.items():
        per_rep = np.sqrt(np.mean(np.square(values), axis=1))
        lo, med, hi = np.percentile(per_rep, [10, 50, 90])
        print(
            f"{name:>14} {rms[name]:>14.5f} {expected[name]:>10.5f} {med:>20.5f} "
            f"{f'[{lo:.5f}, {hi:.5f}]':>20}"
        )
    for name in ("chosen", "chosen-25"):
        for n, target in ((30, "<= 1"), (100, "<= 0.6")):
            measured = rms[f"{name} {n}"] / rms["random 100"]
            ratio = expected[f"{name} {n}"] / expected["random 100"]
            print(
                f"{n} {name} / 100 random: {measured:.2f} measured, {ratio:.2f} predicted "
                f"(target {target})"
            )

    candidates = candidate_pool(setup, 5000, np.random.default_rng(5))
    for criterion in ("A", "D", "E"):
        start = time.perf_counter()
        select(setup, candidates, 30, criterion=criterion)
        print(
            f"select 30 of 5000 ({criterion}): {time.perf_counter() - start:.3f} s (target < 2 s)"
        )
    design = select(setup, candidates, 30)
    print(
        f"30 chosen: tour {design.transit_rad:.1f} rad, estimated cell time "
        f"{design.cell_time_s:.0f} s (the route the probing drives)"
    )
    if args.bounds:
        start = time.perf_counter()
        big = candidate_pool(setup, MAX_POOL, np.random.default_rng(6))
        sampled = time.perf_counter() - start
        start = time.perf_counter()
        select(setup, big, MAX_CONTACTS)
        print(
            f"bounds: sample {MAX_POOL} candidates {sampled:.1f} s, "
            f"select {MAX_CONTACTS} of them {time.perf_counter() - start:.1f} s"
        )


if __name__ == "__main__":
    main()
