"""Cell time per contact on the emulated cell, per phase, old procedure against new.

For the ideal example cell (examples/cell.toml) and the realistic one
(examples/cell_realistic.toml: 125 Hz, noisy encoders and forces, compliant
joints, link errors): design 40 contacts from HOME (``calibration.design.select``,
in visiting order), probe them with the procedure's previous settings
(:data:`OLD`, the baseline, measured in the same run) and with the defaults
of :class:`calibration.probing.ProbingConfig`, and print the mean cell time
per contact of each phase (transit, fast approach, slow approach, confirm,
retract) and the totals. Contact accuracy: the RMS and std of the contacts'
true heights (the emulator's true TCP at the recorded readings against the
true plate, as tests/calibration/test_probing.py measures it). Then the
design's cell-time estimate (:class:`calibration.design.CellTime`) against
the time measured, a 30-contact calibration, and a check of 5 check poses
(``calibration.check_design.choose_check_poses``, the service's check) from
HOME. Targets: at most 2.5 s per contact, a 30-contact calibration in about
75 s, a 5-contact check under 20 s, the contact accuracy unchanged.

    .venv/bin/python -m bench.sim [--contacts 40]

Run it as a module from the repository root: as a script (``python
bench/sim.py``) its own name would shadow the ``sim`` package (the reason the
CPU bench is bench/emulation.py).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from calibration.check_design import choose_check_poses
from calibration.design import CellTime, candidate_pool, select
from calibration.probing import PHASES, ProbingConfig, probe_contacts
from calibration.probing_result import ProbingResult
from calibration.sampler import ContactPoses
from calibration.setup import CellSetup, load_setup
from calibration.tour import in_visiting_order
from sim.config import emulator_config
from sim.emulator import HOME, Emulator

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CELLS = ("cell.toml", "cell_realistic.toml")
POOL = 2000
# The procedure's settings before the cell-time issue (the baseline).
OLD = ProbingConfig(
    fast_speed=0.025,
    search_speed=0.002,
    slow_speed=0.002,
    slow_window=0.0015,
    confident_spread=0.0,
    departure=0.0,
    transit_speed=1.5,
    transit_acceleration=2.5,
    linear_speed=0.25,
)
OLD_CELL_TIME = CellTime(per_contact_s=4.9, per_radian_s=0.27)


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
    chosen = choose_check_poses(setup, pool, 5, sigma_m=2e-5)
    check = in_visiting_order(_take(pool, chosen), home)
    for label, config in (("old", OLD), ("new", ProbingConfig())):
        result, _ = probe(setup, check, config, 3)
        print(
            f"  5-contact check ({label}): {np.nansum(result.cell_time):.1f} s, {len(result)} made"
        )


def _take(poses: ContactPoses, rows: np.ndarray) -> ContactPoses:
    """Return the poses at ``rows``, not marked as in visiting order."""
    return ContactPoses(
        poses.plate_index[rows], poses.q[rows], poses.tcp[rows], poses.approach[rows]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--contacts", type=int, default=40)
    args = parser.parse_args()
    print(f"hidden offsets {TRUE.tolist()} rad; mean cell time per contact [s] by phase")
    for name in CELLS:
        cell_figures(name, args.contacts)


if __name__ == "__main__":
    main()
