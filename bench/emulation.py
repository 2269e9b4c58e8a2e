"""CPU cost of emulated contacts, real-time factor, and a 40-contact calibration's wall time.

For each emulator configuration: probe 40 planned contacts on the example
cell with :func:`calibration.probing.procedure.probe_contacts` (transit, fast and slow
approach, confirming touch, retract) and report CPU seconds per contact,
emulated cell seconds per contact, and the real-time factor (emulated time
over CPU time). Then one full calibration (probe + solve) at the issue's
settings, timed on the wall clock, with the offset and TCP errors it leaves.
Targets: under 0.1 s CPU per contact, under 10 s wall for the calibration.

    .venv/bin/python bench/emulation.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from calibration.design.sampler import sample_contact_poses
from calibration.identify.solver import solve
from calibration.io.setup import load_setup
from calibration.probing.procedure import probe_contacts
from sim.emulator import Emulator, EmulatorConfig
from sim.mjcf import SceneOptions

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
SETUP = Path(__file__).resolve().parents[1] / "examples" / "cell.toml"
N_CONTACTS = 40
CONFIGS = {
    "e-Series 500 Hz, stiff": EmulatorConfig(),
    "CB-series 125 Hz, stiff": EmulatorConfig(sensing_rate=125.0),
    "500 Hz, encoder noise": EmulatorConfig(encoder_noise=1e-5),
    "500 Hz, joint compliance": EmulatorConfig(scene=SceneOptions(compliance=True)),
    "500 Hz, soft contact": EmulatorConfig(scene=SceneOptions(contact_solref=(0.02, 1.0))),
}


def probe_figures(setup, plan, config: EmulatorConfig) -> tuple[float, float, float, int]:
    """Return CPU s per contact, cell s per contact, real-time factor, contacts made."""
    emulator = Emulator(setup, TRUE, np.random.default_rng(1), config)
    cpu = time.process_time()
    result = probe_contacts(emulator, setup, plan)
    cpu = time.process_time() - cpu
    made = len(result)
    return cpu / made, emulator.time() / made, emulator.time() / cpu, made


def calibration_wall(setup, plan) -> tuple[float, float, float, float]:
    """Return wall s of probe + solve, its largest offset error, TCP RMS before/after [m]."""
    rng = np.random.default_rng(5)
    wall = time.perf_counter()
    emulator = Emulator(setup, TRUE, rng, EmulatorConfig(encoder_noise=1e-5))
    result = solve(setup, probe_contacts(emulator, setup, plan).to_samples())
    wall = time.perf_counter() - wall
    workspace = sample_contact_poses(setup, 200, rng).q - TRUE
    before = emulator.true_tcp_error(np.zeros(6), workspace)
    after = emulator.true_tcp_error(result.offsets, workspace)
    return wall, float(np.max(np.abs(result.offsets - TRUE))), before, after


def main() -> None:
    setup = load_setup(SETUP)
    plan = sample_contact_poses(setup, N_CONTACTS, np.random.default_rng(2026))
    print(f"{N_CONTACTS} contacts on {SETUP.name}, hidden offsets {TRUE.tolist()} rad")
    print(
        f"{'configuration':28s} {'CPU s/contact':>14s} {'cell s/contact':>15s} "
        f"{'real-time x':>12s} {'made':>5s}"
    )
    for name, config in CONFIGS.items():
        cpu, cell, factor, made = probe_figures(setup, plan, config)
        print(f"{name:28s} {cpu:14.4f} {cell:15.2f} {factor:12.1f} {made:5d}")
    wall, offset_error, before, after = calibration_wall(setup, plan)
    print(f"\ncalibration (probe {N_CONTACTS} + solve, 500 Hz, noise 1e-5 rad): {wall:.2f} s wall")
    print(
        f"  largest offset error {offset_error * 1e3:.3f} mrad; "
        f"TCP RMS {before * 1e3:.3f} mm before, {after * 1e3:.4f} mm after"
    )


if __name__ == "__main__":
    main()
