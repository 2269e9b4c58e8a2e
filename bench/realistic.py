"""TCP error before and after calibration, on the ideal and on a realistic emulated cell.

The end-to-end run of ``zerocal calibrate`` (plan by optimal design, probe on
the MuJoCo emulator, solve; :func:`service.commands.cell.calibrate_sim`) with the
emulator's options from each setup's ``[sim]`` table
(:func:`sim.config.emulator_config`):

* ideal: ``examples/cell.toml``, no ``[sim]``: an e-Series controller at
  500 Hz with encoder noise and quantisation, stiff contact, rigid joints,
  exact link lengths;
* realistic: ``examples/cell_realistic.toml``: a CB-series controller at
  125 Hz, an add-on wrist sensor's force noise, joint compliance and
  0.1-0.2 mm link-length errors (sources in the file).

For several seeds (each its own poses, sensor noise and workspace), the RMS
TCP error over 300 workspace configurations is printed before calibration
(nominal model), after it, and the floor: with the true offsets, what is left
is what joint offsets cannot model (link errors). Mean and worst over seeds.
The realistic cell with exact links (every other key kept) separates what the
link errors cost from what the controller, sensors and compliance cost.
Then each ``[sim]`` key of the realistic cell that differs from the ideal
cell's, alone on the ideal cell: what each realism term costs.

    .venv/bin/python bench/realistic.py [--seeds 5] [--contacts 40]
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration.design.advise import workspace_configurations
from calibration.io.setup import load_setup
from service.commands.cell import DEFAULT_TRUE_OFFSETS, calibrate_sim
from sim.config import DEFAULT, emulator_config
from sim.emulator import EmulatorConfig

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
CELLS = {"ideal": EXAMPLES / "cell.toml", "realistic": EXAMPLES / "cell_realistic.toml"}
WORKSPACE = 300  # configurations, as `zerocal calibrate` reports


def run(
    path: Path, seed: int, contacts: int, config: EmulatorConfig | None = None
) -> tuple[float, float, float, float]:
    """Return TCP RMS before, after, floor [m] and the largest offset error [rad].

    ``config``: the emulator's options; those of the setup at ``path`` by default.
    """
    config = config or emulator_config(load_setup(path))
    outcome = calibrate_sim(path, n=contacts, seed=seed, config=config)
    emulator = outcome.probe.emulator
    # The workspace calibrate_sim measured on (same generator and seed).
    workspace = workspace_configurations(
        outcome.probe.setup.robot, WORKSPACE, np.random.default_rng(seed + 1)
    )
    floor = emulator.true_tcp_error(outcome.true_offsets, workspace)
    offset_error = float(np.max(np.abs(outcome.calibration.offsets - outcome.true_offsets)))
    return outcome.tcp_error_before_m, outcome.tcp_error_after_m, floor, offset_error


def _realistic_config(keys: list[str]) -> EmulatorConfig:
    """Return the emulator options of the realistic cell's [sim] restricted to ``keys``."""
    setup = load_setup(CELLS["realistic"])
    table = {key: setup.sim_table[key] for key in keys}
    return emulator_config(replace(setup, sim_table=table, sim_lines={}))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="runs per cell (seeds 0..N-1)")
    parser.add_argument("--contacts", type=int, default=40, help="contacts per calibration")
    args = parser.parse_args(argv)
    print(
        f"{args.contacts} designed contacts per run, seeds 0..{args.seeds - 1}, hidden offsets "
        f"{DEFAULT_TRUE_OFFSETS.tolist()} rad; TCP RMS over {WORKSPACE} workspace poses, mm"
    )
    columns = ("before", "after", "floor")
    print(f"{'cell':22s} {'seed':>4s} " + " ".join(f"{c:>8s}" for c in columns) + "  offset err")
    for name, path in CELLS.items():
        rows = np.array([run(path, seed, args.contacts) for seed in range(args.seeds)])
        for seed, (before, after, floor, offset_error) in enumerate(rows):
            print(
                f"{name:22s} {seed:4d} {before * 1e3:8.3f} {after * 1e3:8.3f} "
                f"{floor * 1e3:8.3f} {offset_error:12.2e} rad"
            )
        _summary(name, rows)
    keys = list(load_setup(CELLS["realistic"]).sim_table)
    exact_links = _realistic_config([k for k in keys if k != "link_errors"])
    rows = [run(CELLS["realistic"], s, args.contacts, exact_links) for s in range(args.seeds)]
    _summary("realistic, exact links", np.array(rows))
    print("each [sim] key of the realistic cell alone, on the ideal cell (means over seeds):")
    for key in keys:
        config = _realistic_config([key])
        if config == DEFAULT:
            continue  # the ideal cell has this value already
        rows = [run(CELLS["ideal"], s, args.contacts, config) for s in range(args.seeds)]
        _summary(key, np.array(rows))


def _summary(name: str, rows: np.ndarray) -> None:
    """Print the mean over seeds of (before, after, floor [m], offset error [rad]) rows."""
    mean, worst = rows.mean(axis=0), rows.max(axis=0)
    print(
        f"{name:22s} mean {mean[0] * 1e3:8.3f} {mean[1] * 1e3:8.3f} {mean[2] * 1e3:8.3f} "
        f"{mean[3]:12.2e} rad   (worst after: {worst[1] * 1e3:.3f} mm)"
    )


if __name__ == "__main__":
    main()
