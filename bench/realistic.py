"""TCP error after calibration on the emulated cells, offsets-only against the level chosen.

Each row probes its cell once on the MuJoCo emulator at the poses
``zerocal calibrate`` designs for ``auto`` (:func:`service.commands.cell.probe_sim`
with ``model="auto"``: the design serves the geometric level) and solves the
same contacts twice with :func:`calibration.identify.kinematic.solve_model`:
``model="offsets"`` (the baseline, the paper's model) and ``model="auto"`` (the
level chosen by held-out contacts, what ``zerocal calibrate`` runs). Both
solves, the floor's and the design weigh the contacts with the noise the
setup declares (``[noise]``, :func:`service.commands.cell.setup_noise`; the
emulated e-Series default when it declares none), as ``zerocal calibrate``
does. The emulator's options come from each setup's ``[sim]`` table
(:func:`sim.config.emulator_config`).

Figures per row, mean and worst over seeds (each seed its own poses, sensor
noise, workspace and task region):

* the TCP error RMS of the identified model (placement errors included)
  against the emulator's truth over the whole working volume (300 random
  configurations within the limits, the ones ``zerocal calibrate`` reports)
  and over the plates' task region (300 candidate contact poses of the
  setup's plates, :func:`calibration.design.design.candidate_pool`: where the
  arm works near the plates);
* the level ``auto`` chose per seed (o offsets, l lengths, g geometric), how
  many verdicts were ok, ``tcp_error_predicted_mm`` and its ratio to the
  measured working-volume error (the issue wants 0.5-2x on every row);
* the floor: the same contacts refitted (offsets only) on a setup whose arm
  and plates are the true ones (:func:`sim.mjcf.true_model` of the ``[sim]``
  link and frame errors): what compliance, sensing and noise leave.

Rows (issue 22's table; ``--rows`` picks, comma-separated):

* ``ideal``: ``examples/cell.toml``, no ``[sim]``, 40 contacts;
* ``realistic-exact``: ``examples/cell_realistic.toml`` with its
  ``link_errors`` removed (CB-series sensing and compliance only), its own
  ``[noise]``, 40;
* ``realistic``: the example as it is (0.1-0.2 mm link-length errors), 40;
* ``frames-1``: the realistic cell's one plate with the ``[sim]`` of
  ``examples/cell_three_plates.toml`` (``frame_errors`` of 0.1-0.25 mm and
  0.3-0.45 mrad on all seven placements), 40;
* ``frames-3-60``, ``frames-3-120``: ``examples/cell_three_plates.toml``;
* ``gauge-60``, ``gauge-120``: ``examples/cell_gauge.toml`` (the three plates
  plus a step gauge of two estimated faces at a known 0.150 m). Should the
  pose design fail on a seed (``LinAlgError``), or give an estimated plate
  too few contacts to solve (``InsufficientSamples``), or lead the arm into a
  robot error that aborts the run (a ``ProtectiveStop``), that seed is probed
  again at random poses and says why (the design gives every estimated plate
  seven poses since ``97af1bb``: the first two should no longer happen).
  Any row does the same.
* ``key:NAME``: each ``[sim]`` key of the realistic cell that differs from
  the ideal cell's, alone on the ideal cell (whose noise is the emulated
  default: no ``[noise]``), 40: what each realism term costs.

Then the targets of the issue per row, MET or MISSED (the TCP target judged on
the worst seed), and the solve time of a full-model (``geometric``) solve of
100 contacts against the offsets solve of the same contacts.

    .venv/bin/python -m bench.realistic [--seeds 5] [--rows ideal,realistic] [--contacts N]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from calibration.design.advise import workspace_configurations
from calibration.design.design import candidate_pool
from calibration.errors import InsufficientSamples, RobotError
from calibration.identify.kinematic import solve_model
from calibration.identify.solver import CalibrationResult
from calibration.identify.verdict import MAX_TCP_ERROR_M
from calibration.io.setup import CellSetup, load_setup
from calibration.models.kinematics import tcp_positions
from service.commands.cell import (
    DEFAULT_TRUE_OFFSETS,
    ProbeOutcome,
    model_tcp_error,
    probe_sim,
    setup_noise,
)
from sim.config import DEFAULT, emulator_config
from sim.emulator import Emulator, EmulatorConfig
from sim.mjcf import true_model

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
IDEAL = EXAMPLES / "cell.toml"
REALISTIC = EXAMPLES / "cell_realistic.toml"
THREE_PLATES = EXAMPLES / "cell_three_plates.toml"
GAUGE = EXAMPLES / "cell_gauge.toml"
WORKSPACE = 300  # configurations, as `zerocal calibrate` reports
TASK_REGION = 300  # candidate contact poses near the plates
TASK_SEED = 10_000  # the task region's generator is default_rng(TASK_SEED + seed)
RATIO_RANGE = (0.5, 2.0)  # predicted / measured, the bound on every row
LEVEL_LETTER = {"offsets": "o", "lengths": "l", "geometric": "g", "elastic": "e"}
COVERAGE_WORDS = "do not cover the workspace"  # calibration.identify.verdict.tcp_coverage_reason


def _sim_of(setup_path: Path, sim_table: Mapping[str, Any]) -> EmulatorConfig:
    """Return the emulator options of the setup at ``setup_path`` with [sim] ``sim_table``."""
    setup = load_setup(setup_path)
    return emulator_config(replace(setup, sim_table=dict(sim_table), sim_lines={}))


def _realistic_without_link_errors() -> EmulatorConfig:
    table = load_setup(REALISTIC).sim_table
    return _sim_of(REALISTIC, {k: v for k, v in table.items() if k != "link_errors"})


def _realistic_plate_three_plates_sim() -> EmulatorConfig:
    return _sim_of(REALISTIC, load_setup(THREE_PLATES).sim_table)


@dataclass(frozen=True, kw_only=True)
class Row:
    """One row of the table: a cell, its contact count and the issue's targets."""

    name: str
    path: Path
    contacts: int
    config: Callable[[], EmulatorConfig] | None = None  # the setup's own [sim] when None
    target_mm: float | None = None  # TCP RMS over the working volume, auto, every seed
    verdict: str | None = None  # "ok" on every seed, "not covered" on every seed, "honest"
    level: str | None = None  # the level auto must choose on every seed
    note: str = ""


ROWS: dict[str, Row] = {
    row.name: row
    for row in (
        Row(name="ideal", path=IDEAL, contacts=40, target_mm=0.008, level="offsets"),
        Row(
            name="realistic-exact",
            path=REALISTIC,
            contacts=40,
            config=_realistic_without_link_errors,
            target_mm=0.04,
            verdict="ok",
        ),
        Row(name="realistic", path=REALISTIC, contacts=40, target_mm=0.12, verdict="ok"),
        Row(
            name="frames-1",
            path=REALISTIC,
            contacts=40,
            config=_realistic_plate_three_plates_sim,
            target_mm=0.4,
            verdict="not covered",
        ),
        Row(name="frames-3-60", path=THREE_PLATES, contacts=60, target_mm=0.15, verdict="honest"),
        Row(name="frames-3-120", path=THREE_PLATES, contacts=120, target_mm=0.12, verdict="honest"),
        Row(name="gauge-60", path=GAUGE, contacts=60, target_mm=0.05, verdict="ok"),
        Row(name="gauge-120", path=GAUGE, contacts=120, target_mm=0.05, verdict="ok"),
    )
}


def _key_rows() -> dict[str, Row]:
    """Return a row per [sim] key of the realistic cell that the ideal cell lacks, alone."""
    rows = {}
    table = load_setup(REALISTIC).sim_table
    for key in table:
        config = _sim_of(IDEAL, {key: table[key]})
        if config == DEFAULT:
            continue  # the ideal cell has this value already
        rows[f"key:{key}"] = Row(
            name=f"key:{key}",
            path=IDEAL,
            contacts=40,
            config=partial(_sim_of, IDEAL, {key: table[key]}),
        )
    return rows


@dataclass(frozen=True, kw_only=True)
class SeedFigures:
    """One seed of one row: errors [m] over the working volume (vol) and the task region."""

    seed: int
    contacts: int
    failed: int
    before: float
    offsets_vol: float
    offsets_task: float
    auto_vol: float
    auto_task: float
    floor_vol: float
    floor_task: float
    level: str
    ok: bool
    not_covered: bool
    predicted: float  # auto's tcp_error_predicted_m
    offsets_predicted: float
    fallback: str  # why the designed poses were replaced by random ones ("" when they were not)


def _probe(
    row: Row, seed: int, contacts: int, config: EmulatorConfig, *, design: bool
) -> tuple[ProbeOutcome, dict[str, CalibrationResult]]:
    """Probe the row's cell once at auto's poses and solve its contacts offsets-only and auto."""
    probed = probe_sim(row.path, n=contacts, seed=seed, config=config, design=design, model="auto")
    samples = probed.result.to_samples()
    noise = setup_noise(probed.setup)
    solved = {
        model: solve_model(probed.setup, samples, model=model, noise=noise)
        for model in ("offsets", "auto")
    }
    return probed, solved


def _true_setup(setup: CellSetup, emulator: Emulator, config: EmulatorConfig) -> CellSetup:
    """Return ``setup`` with the true arm and the true plates, all known (the floor's)."""
    robot = true_model(setup.robot, config.scene.link_errors, config.scene.frame_errors)
    plates = tuple(replace(p, estimate=False) for p in emulator.true_plates())
    return replace(setup, robot=robot, plates=plates, distances=())


def _floor(
    probed: ProbeOutcome, config: EmulatorConfig, q: tuple[np.ndarray, ...]
) -> tuple[float, ...]:
    """Return the floor's TCP RMS [m] at each of ``q`` ((k, 6) arrays of readings [rad])."""
    setup, emulator, samples = probed.setup, probed.emulator, probed.result.to_samples()
    true_setup = _true_setup(setup, emulator, config)
    result = solve_model(true_setup, samples, model="offsets", noise=setup_noise(setup))
    out = []
    for configurations in q:
        model = tcp_positions(
            true_setup.robot, configurations + result.offsets, setup.probe.tcp_in_flange
        )
        error = emulator.true_tcp(configurations) - model
        out.append(float(np.sqrt(np.mean(np.sum(error**2, axis=1)))))
    return tuple(out)


def run(row: Row, seed: int, contacts: int | None = None) -> SeedFigures:
    """Probe the row's cell once at ``seed`` and return the figures of both solves and the floor.

    Should the pose design fail, give an estimated plate too few contacts to
    solve, or lead the arm into a robot error that aborts the run, the row is
    probed again at random poses and says why.
    """
    n = contacts or row.contacts
    config = row.config() if row.config is not None else emulator_config(load_setup(row.path))
    fallback = ""
    try:
        probed, solved = _probe(row, seed, n, config, design=True)
    except (np.linalg.LinAlgError, InsufficientSamples, RobotError) as error:
        fallback = f"{type(error).__name__}: {error}"
        probed, solved = _probe(row, seed, n, config, design=False)
    setup, emulator = probed.setup, probed.emulator
    samples = probed.result.to_samples()
    workspace = workspace_configurations(setup.robot, WORKSPACE, np.random.default_rng(seed + 1))
    task = candidate_pool(setup, TASK_REGION, np.random.default_rng(TASK_SEED + seed)).q
    floor_vol, floor_task = _floor(probed, config, (workspace, task))
    auto, offsets = solved["auto"], solved["offsets"]
    assert auto.model is not None and offsets.model is not None  # solve_model always sets it
    return SeedFigures(
        seed=seed,
        contacts=len(samples),
        failed=len(probed.result.failures),
        before=emulator.true_tcp_error(np.zeros(6), workspace),
        offsets_vol=model_tcp_error(emulator, offsets, workspace),
        offsets_task=model_tcp_error(emulator, offsets, task),
        auto_vol=model_tcp_error(emulator, auto, workspace),
        auto_task=model_tcp_error(emulator, auto, task),
        floor_vol=floor_vol,
        floor_task=floor_task,
        level=auto.model.level,
        ok=auto.verdict.ok,
        not_covered=any(COVERAGE_WORDS in reason for reason in auto.verdict.reasons),
        predicted=auto.model.tcp_error_predicted_m,
        offsets_predicted=offsets.model.tcp_error_predicted_m,
        fallback=fallback,
    )


# -- printing ---------------------------------------------------------------


def noise_line(rows: Iterable[Row]) -> str:
    """Return the noise each row's setup is solved with, per setup file."""
    seen: dict[str, str] = {}
    for row in rows:
        setup = load_setup(row.path)
        noise = setup_noise(setup)
        origin = "its [noise]" if setup.noise is not None else "no [noise]: the emulated default"
        seen.setdefault(
            row.path.name,
            f"{row.path.name} q_std {noise.q_std:.2g} rad, p_std {noise.p_std:.2g} m ({origin})",
        )
    return "noise of the solves: " + "; ".join(seen.values())


def _mm(x: float) -> str:
    return f"{x * 1e3:.4f}" if x < 1e-3 else f"{x * 1e3:.3f}"


def _pair(values: np.ndarray) -> str:
    """Return 'mean/worst' [mm] of errors [m]."""
    return f"{_mm(float(values.mean()))}/{_mm(float(values.max()))}"


def print_seed(row: Row, f: SeedFigures) -> None:
    ratio = f.predicted / f.auto_vol if f.auto_vol > 0 else float("inf")
    note = f"  random poses, the designed ones failed: {f.fallback}" if f.fallback else ""
    failed = f" {f.failed} failed" if f.failed else ""
    print(
        f"{row.name:16s} {f.seed:4d} {f.contacts:4d}{failed:>9s} {_mm(f.before):>7s} "
        f"{_mm(f.offsets_vol):>8s} {_mm(f.offsets_task):>8s} {_mm(f.auto_vol):>8s} "
        f"{_mm(f.auto_task):>8s} {_mm(f.floor_vol):>8s} {_mm(f.floor_task):>8s} "
        f"{f.level:>9s} {'ok' if f.ok else 'NOT ok':>6s} {_mm(f.predicted):>8s} {ratio:6.2f}"
        f"{note}",
        flush=True,
    )


SEED_HEADER = (
    f"{'row':16s} {'seed':>4s} {'n':>4s} {'':>9s} {'before':>7s} {'off vol':>8s} "
    f"{'off task':>8s} {'auto vol':>8s} {'autotask':>8s} {'floorvol':>8s} {'floortsk':>8s} "
    f"{'level':>9s} {'verdict':>6s} {'pred':>8s} {'ratio':>6s}"
)


def summary_line(row: Row, figures: list[SeedFigures]) -> str:
    def get(name: str) -> np.ndarray:
        return np.array([getattr(f, name) for f in figures])

    ratios = get("predicted") / get("auto_vol")
    levels = "".join(LEVEL_LETTER.get(f.level, "?") for f in figures)
    ok = f"{sum(f.ok for f in figures)}/{len(figures)}"
    return (
        f"{row.name:16s} {row.contacts:4d} {_pair(get('offsets_vol')):>15s} "
        f"{_pair(get('auto_vol')):>15s} {_pair(get('offsets_task')):>15s} "
        f"{_pair(get('auto_task')):>15s} {_pair(get('floor_vol')):>15s} {levels:>6s} "
        f"{ok:4s} {_mm(float(get('predicted').mean())):>7s} "
        f"{ratios.min():5.2f}-{ratios.max():<5.2f}"
    )


SUMMARY_HEADER = (
    f"{'row':16s} {'n':>4s} {'offsets vol':>15s} {'auto vol':>15s} {'offsets task':>15s} "
    f"{'auto task':>15s} {'floor vol':>15s} {'levels':>6s} {'ok':4s} {'pred':>7s} "
    f"{'pred/measured':>11s}"
)


def targets_line(row: Row, figures: list[SeedFigures]) -> str | None:
    """Return the row's targets, each MET or MISSED, or None for a row without targets."""
    if row.target_mm is None:
        return None
    auto = np.array([f.auto_vol for f in figures])
    worst = float(auto.max())
    parts = [
        f"TCP <= {row.target_mm:g} mm: {'MET' if worst * 1e3 <= row.target_mm else 'MISSED'} "
        f"(worst {_mm(worst)}, mean {_mm(float(auto.mean()))})"
    ]
    n = len(figures)
    if row.verdict == "ok":
        ok = sum(f.ok for f in figures)
        parts.append(f"verdict ok: {'MET' if ok == n else 'MISSED'} ({ok}/{n})")
    elif row.verdict == "not covered":
        says = sum(f.not_covered for f in figures)
        parts.append(f"verdict says not covered: {'MET' if says == n else 'MISSED'} ({says}/{n})")
    elif row.verdict == "honest":
        honest = sum(f.ok == (f.auto_vol <= MAX_TCP_ERROR_M) for f in figures)
        parts.append(
            f"verdict honest (ok iff measured <= {MAX_TCP_ERROR_M * 1e3:g} mm): "
            f"{'MET' if honest == n else 'MISSED'} ({honest}/{n})"
        )
    if row.level is not None:
        chosen = sum(f.level == row.level for f in figures)
        parts.append(f"level {row.level}: {'MET' if chosen == n else 'MISSED'} ({chosen}/{n})")
    ratios = np.array([f.predicted / f.auto_vol for f in figures])
    inside = int(np.sum((ratios >= RATIO_RANGE[0]) & (ratios <= RATIO_RANGE[1])))
    parts.append(
        f"prediction within {RATIO_RANGE[0]:g}-{RATIO_RANGE[1]:g}x: "
        f"{'MET' if inside == n else 'MISSED'} ({inside}/{n})"
    )
    fell_back = sum(bool(f.fallback) for f in figures)
    if fell_back:
        parts.append(f"random poses on {fell_back}/{n} seeds (the designed ones failed)")
    return f"{row.name:16s} " + "; ".join(parts)


# -- solve time -------------------------------------------------------------


def solve_times(seed: int = 0, contacts: int = 100, rounds: int = 20) -> None:
    """Print the median time of a geometric and an offsets solve of the same contacts."""
    probed = probe_sim(THREE_PLATES, n=contacts, seed=seed, model="auto")
    setup, samples = probed.setup, probed.result.to_samples()
    noise = setup_noise(setup)
    times: dict[str, list[float]] = {"geometric": [], "offsets": []}
    for _ in range(rounds):  # alternately, so that both see the same machine state
        for model in times:
            start = time.perf_counter()
            solve_model(setup, samples, model=model, noise=noise)
            times[model].append(time.perf_counter() - start)
    auto = []
    for _ in range(5):
        start = time.perf_counter()
        solve_model(setup, samples, model="auto", noise=noise)
        auto.append(time.perf_counter() - start)
    geometric, offsets = (np.array(times[m]) for m in ("geometric", "offsets"))
    print(
        f"solve of {len(samples)} contacts ({THREE_PLATES.name}, seed {seed}), median of {rounds}, "
        f"wall: geometric {np.median(geometric) * 1e3:.1f} ms, offsets "
        f"{np.median(offsets) * 1e3:.1f} ms (ratio {np.median(geometric / offsets):.1f}x, "
        f"median of the per-round ratios); auto (cross-validated level choice, then its solve) "
        f"{np.median(auto) * 1e3:.0f} ms (median of 5). Target: geometric under 10 ms."
    )


def main(argv: list[str] | None = None) -> None:
    rows = {**ROWS, **_key_rows()}
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="runs per row (seeds 0..N-1)")
    parser.add_argument(
        "--rows",
        default=",".join(rows),
        help=f"comma-separated rows (default all: {', '.join(rows)}); 'solve-time' is separate",
    )
    parser.add_argument("--contacts", type=int, help="contacts for every row (default: the row's)")
    parser.add_argument("--no-solve-time", action="store_true", help="skip the solve timing")
    args = parser.parse_args(argv)
    chosen = [name.strip() for name in args.rows.split(",") if name.strip()]
    unknown = [name for name in chosen if name not in rows]
    if unknown:
        parser.error(f"unknown rows {unknown}; known: {', '.join(rows)}")
    if args.contacts is not None:
        rows = {name: replace(row, contacts=args.contacts) for name, row in rows.items()}
    print(
        f"seeds 0..{args.seeds - 1}, hidden offsets {DEFAULT_TRUE_OFFSETS.tolist()} rad; "
        f"TCP RMS, mm, of the identified model against the truth over {WORKSPACE} working-volume "
        f"configurations (vol) and {TASK_REGION} candidate contact poses of the plates (task); "
        f"offsets-only (off) and auto on the same contacts; floor: offsets refitted with the "
        f"true arm and plates; pred: auto's tcp_error_predicted_mm; ratio: pred / auto vol",
        flush=True,
    )
    print(noise_line(rows[name] for name in chosen), flush=True)
    print(SEED_HEADER, flush=True)
    results: dict[str, list[SeedFigures]] = {}
    started = time.perf_counter()
    for name in chosen:
        row = rows[name]
        results[name] = []
        for seed in range(args.seeds):
            figures = run(row, seed)
            results[name].append(figures)
            print_seed(row, figures)
    print(f"\n({time.perf_counter() - started:.0f} s of wall time for the rows)")
    print("\nmean/worst over seeds, mm; levels per seed (o offsets, l lengths, g geometric)")
    print(SUMMARY_HEADER)
    for name in chosen:
        print(summary_line(rows[name], results[name]))
    print("\ntargets (issue 22), auto, every seed:")
    for name in chosen:
        line = targets_line(rows[name], results[name])
        if line is not None:
            print(line)
    if not args.no_solve_time:
        print()
        solve_times()


if __name__ == "__main__":
    main()
