"""``zerocal study``: the paper's Table 1 and Figure 2 on the emulated cell, options and output.

The work is in :mod:`service.commands.study`, imported when the command runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from service.cli.console import Console
from service.cli.options import AddCommand, json_option, seed_option

if TYPE_CHECKING:
    from service.commands.study import StudyOutcome


def add_study_command(command: AddCommand) -> None:
    """Add ``zerocal study``."""
    study = command(
        "study",
        "reproduce the paper's Table 1 and Figure 2 on the emulated cell",
        seed_option(2012),
        json_option(),
        handler=_study,
    )
    study.add_argument(
        "setup",
        type=Path,
        nargs="?",
        metavar="SETUP",
        help="cell setup (TOML); default: the paper's cell (examples/cell.toml)",
    )
    study.add_argument(
        "--output-dir",
        type=Path,
        default=Path("out/study"),
        metavar="DIR",
        help="folder for the runs CSV and the figures",
    )
    study.add_argument("--quick", action="store_true", help="a small grid (a minute, for tests)")


def _study(args: argparse.Namespace, console: Console) -> bool:
    from service.commands import study

    outcome = study.run(
        args.setup,
        args.output_dir,
        seed=args.seed,
        quick=args.quick,
        progress=console.progress.steps,
        probe_progress=console.progress.probing,
    )
    console.show(args.json, outcome.to_json(), format_study(outcome))
    return True


def format_study(outcome: StudyOutcome) -> str:
    """Return Table 1 beside the paper's values and their ratio."""
    import numpy as np

    from calibration.identify.study import PAPER_P_NOISE, PAPER_Q_NOISE, PAPER_TABLE1

    lines = [
        f"Table 1: RMS offset error [rad], mean over sizes 70..130 of the worst of "
        f"{max(r.run for r in outcome.runs) + 1} runs "
        f"({outcome.identifiable} identifiable offsets, pool of {outcome.pool_size} emulated "
        "contacts)",
        f"{'q noise':>10} {'p noise':>9} {'zerocal':>9} {'paper':>9} {'ratio':>7}",
    ]
    for i, dq in enumerate(PAPER_Q_NOISE):
        for j, dp in enumerate(PAPER_P_NOISE):
            if i >= outcome.table.shape[0] or j >= outcome.table.shape[1]:
                continue
            ours = outcome.table[i, j]
            if np.isnan(ours):
                continue
            paper = PAPER_TABLE1[i, j]
            lines.append(f"{dq:>10.4f} {dp:>9.4f} {ours:>9.5f} {paper:>9.5f} {ours / paper:>7.2f}")
    lines += [f"note (RMS over the identifiable offsets only): {r}" for r in outcome.reasons]
    failed = [r for r in outcome.runs if r.error]
    if failed:
        lines.append(
            f"{len(failed)} calibrations failed and are left out, e.g. size "
            f"{failed[0].size}: {failed[0].error}"
        )
    lines.append(
        f"probing {outcome.probe_s:.1f} s, study {outcome.study_s:.1f} s; wrote "
        + ", ".join(str(f) for f in outcome.files)
    )
    return "\n".join(lines)
