"""Cell time per contact on the emulated cell, per phase, old procedure against new.

For the ideal example cell (examples/cell.toml) and the realistic one
(examples/cell_realistic.toml: 125 Hz, noisy encoders and forces, compliant
joints, link errors): design 40 contacts from HOME (``calibration.design.design.select``,
in visiting order), probe them with the procedure's previous settings
(:data:`OLD`, the baseline, measured in the same run) and with the defaults
of :class:`calibration.probing.procedure.ProbingConfig`, and print the mean cell time
per contact of each phase (transit, fast approach, slow approach, confirm,
retract) and the totals. Contact accuracy: the RMS and std of the contacts'
true heights (the emulator's true TCP at the recorded readings against the
true plate, as tests/calibration/test_probing.py measures it). Per-contact
figures are over the contacts made (a failed pose's time counts in the
total). Then the
design's cell-time estimate (:class:`calibration.design.design.CellTime`) against
the time measured, a 30-contact calibration, and a check of 5 check poses
(``calibration.design.check.choose_check_poses``, the service's check) from
HOME. Targets: at most 2.5 s per contact, a 30-contact calibration in about
75 s, a 5-contact check under 20 s, the contact accuracy unchanged.

    .venv/bin/python -m bench.sim [--contacts 40]

Run it as a module from the repository root: as a script (``python
bench/sim.py``) its own name would shadow the ``sim`` package (the reason the
CPU bench is bench/emulation.py).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration.design.check import choose_check_poses
from calibration.design.design import CellTime, candidate_pool, select
from calibration.design.ik import standoff_solutions
from calibration.design.sampler import ContactPoses
from calibration.design.tour import in_visiting_order
from calibration.design.transit import path_is_clear
from calibration.io.setup import CellSetup, load_setup
from calibration.probing.procedure import PHASES, ProbingConfig, probe_contacts
from calibration.probing.result import ProbingResult
from sim.config import emulator_config
from sim.emulator import HOME, Emulator

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CELLS = ("cell.toml", "cell_realistic.toml")
POOL = 2000
# The procedure's settings before the cell-time work: the baseline this bench and
# tests/calibration/probing/test_probing_cell_time.py compare the defaults against.
BEFORE_CELL_TIME = ProbingConfig(
    fast_speed=0.025,
    search_speed=0.002,
    slow_speed=0.002,
    slow_window=0.0015,
    confirm_backoff=0.0003,
    confident_spread=0.0,
    departure=0.0,
    transit_speed=1.5,
    transit_acceleration=2.5,
)
# The baseline as measured, with its linear speed.
OLD = replace(BEFORE_CELL_TIME, linear_speed=0.25)
OLD_CELL_TIME = CellTime(per_contact_s=4.9, per_radian_s=0.27, per_run_s=0.0)  # before refit


def true_heights(setup: CellSetup, emulator: Emulator, result: ProbingResult) -> np.ndarray:
    """Return each contact's true distance from its true plane [m], shape (n_contacts,)."""
    tcp = emulator.true_tcp(result.q_read)
    normals = np.array([setup.plates[p].normal for p in result.plate_index])
    planes = np.array(
        [setup.plates[p].plane_height(setup.probe.radius) for p in result.plate_index]
    )
    return np.einsum("ni,ni->n", tcp, normals) - planes


def probe(setup: CellSetup, poses: ContactPoses, config: ProbingConfig, seed: int):
    """Return the result and the emulator of probing ``poses`` from HOME."""
    emulator = Emulator(setup, TRUE, np.random.default_rng(seed), emulator_config(setup))
    return probe_contacts(emulator, setup, poses, config=config), emulator


def report(name: str, setup: CellSetup, result: ProbingResult, emulator: Emulator) -> None:
    """Print one row: mean seconds per contact of each phase, total, accuracy."""
    per_contact = np.nansum(result.phase_time, axis=0) / max(len(result), 1)
    heights = true_heights(setup, emulator, result)
    cells = " ".join(f"{v:9.3f}" for v in per_contact)
    print(
        f"  {name:4s} {cells} {per_contact.sum():9.3f} {np.nansum(result.cell_time):8.1f} "
        f"{len(result):3d}/{len(result.cell_time):<3d} {np.sqrt(np.mean(heights**2)) * 1e6:8.2f} "
        f"{np.std(heights) * 1e6:7.2f}"
    )


def header() -> None:
    """Print the table's column names."""
    names = " ".join(f"{p[:9]:>9s}" for p in PHASES)
    totals = f"{'s/contact':>9s} {'total s':>8s} {'made':>7s} {'RMS um':>8s} {'std um':>7s}"
    print(f"  {'':4s} {names} {totals}")


def cell_figures(name: str, n_contacts: int) -> None:
    """Print the per-phase table, the estimate against the measurement, and the check."""
    setup = load_setup(EXAMPLES / name)
    rng = np.random.default_rng(2026)
    pool = candidate_pool(setup, POOL, rng)
    home = np.array(HOME)
    design = select(setup, pool, n_contacts, q_start=home)
    print(
        f"\n{name}: {n_contacts} designed contacts from HOME, transit {design.transit_rad:.2f} rad"
    )
    header()
    measured = {}
    for label, config, seed in (("old", OLD, 1), ("new", ProbingConfig(), 1)):
        result, emulator = probe(setup, design.poses, config, seed)
        report(label, setup, result, emulator)
        measured[label] = float(np.nansum(result.cell_time))
    estimate_old = OLD_CELL_TIME.route(n_contacts, design.transit_rad)
    estimate_new = CellTime().route(n_contacts, design.transit_rad)
    print(
        f"  design estimate: old model {estimate_old:.1f} s vs old measured "
        f"{measured['old']:.1f} s; CellTime() {estimate_new:.1f} s vs new measured "
        f"{measured['new']:.1f} s"
    )
    thirty = select(setup, pool, 30, q_start=home)
    result, _ = probe(setup, thirty.poses, ProbingConfig(), 2)
    print(
        f"  30-contact calibration: {np.nansum(result.cell_time):.1f} s measured "
        f"(CellTime() estimate {thirty.cell_time_s:.1f} s), {len(result)} made"
    )
    for label, candidates in (("pool", pool), ("clear pool", clear_of_plates(setup, pool))):
        chosen = choose_check_poses(setup, candidates, 5, sigma_m=2e-5)
        check = in_visiting_order(_take(candidates, chosen), home)
        print(f"  5-contact check from HOME, check_design poses from the {label}:")
        for name, config in (("old", OLD), ("new", ProbingConfig())):
            result, emulator = probe(setup, check, config, 3)
            report(name, setup, result, emulator)
        route = np.vstack([home, check.q[result.pose_index]])  # as driven by the new run
        transit = float(np.sum(np.max(np.abs(np.diff(route, axis=0)), axis=1)))
        print(f"       CellTime() estimate {CellTime().route(len(result), transit):.1f} s")


def clear_of_plates(setup: CellSetup, pool: ContactPoses) -> ContactPoses:
    """Return the poses whose clearance configuration is itself clear of the plates.

    The candidate pool holds some that are not (the transit then finds no
    path to them: NoSafeTransit); the check design does not look.
    """
    q_clear, reached = standoff_solutions(setup, pool.q, pool.approach, ProbingConfig().clearance)
    keep = [
        i for i in range(len(pool)) if reached[i] and path_is_clear(setup, q_clear[i], q_clear[i])
    ]
    return _take(pool, np.array(keep, dtype=int))


def _take(poses: ContactPoses, rows: np.ndarray) -> ContactPoses:
    """Return the poses at ``rows``, not marked as in visiting order."""
    return ContactPoses(
        poses.plate_index[rows], poses.q[rows], poses.tcp[rows], poses.approach[rows]
    )


def fit() -> None:
    """Print the least-squares fit of the cell-time model to designed runs of both cells.

    Runs of 10 to 60 designed contacts and a 5-contact check from HOME,
    three pools each (the route of the contacts made); the model
    is ``per_run_s + n * per_contact_s + transit_rad * per_radian_s``.
    """
    rows, measured = [], []
    home = np.array(HOME)
    for name in CELLS:
        setup = load_setup(EXAMPLES / name)
        for seed in (11, 12, 13):
            pool = candidate_pool(setup, POOL, np.random.default_rng(seed))
            routes = [select(setup, pool, n, q_start=home).poses for n in (10, 20, 40, 60)]
            chosen = choose_check_poses(setup, pool, 5, sigma_m=2e-5)
            routes.append(in_visiting_order(_take(pool, chosen), home))
            for poses in routes:
                result, _ = probe(setup, poses, ProbingConfig(), seed)
                route = np.vstack([home, poses.q[result.pose_index]])  # as driven
                transit = float(np.sum(np.max(np.abs(np.diff(route, axis=0)), axis=1)))
                rows.append((1.0, len(result), transit))
                measured.append(float(np.nansum(result.cell_time)))
    x, y = np.array(rows), np.array(measured)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    residual = y - x @ coef
    for (_, n, rad), measured_s, r in zip(rows, y, residual, strict=True):
        print(f"  {int(n):3d} contacts {rad:6.2f} rad: {measured_s:6.1f} s, fit {r:+.1f} s off")
    print(
        f"fit over {len(y)} runs: per_run_s {coef[0]:.2f}, per_contact_s {coef[1]:.3f}, "
        f"per_radian_s {coef[2]:.3f}; residual RMS {np.sqrt(np.mean(residual**2)):.2f} s, "
        f"largest {np.max(np.abs(residual)):.2f} s"
    )
    estimate = np.array([CellTime().route(int(n), rad) for _, n, rad in rows])
    error = estimate - y
    print(
        f"CellTime() against these runs: mean error {np.mean(error):+.2f} s, "
        f"RMS {np.sqrt(np.mean(error**2)):.2f} s, largest relative {np.max(np.abs(error) / y):.1%}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--contacts", type=int, default=40)
    parser.add_argument("--fit", action="store_true", help="fit the cell-time model instead")
    args = parser.parse_args()
    if args.fit:
        fit()
        return
    print(f"hidden offsets {TRUE.tolist()} rad; mean cell time per contact [s] by phase")
    for name in CELLS:
        cell_figures(name, args.contacts)


if __name__ == "__main__":
    main()
