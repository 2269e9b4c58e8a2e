"""The ``zerocal`` command: argument parsing and output only; the work is in commands.

Exit codes: 0 success, 1 other zerocal error, 2 bad input (file, line,
problem), 3 too few contacts, 4 poor observability, 5 unreachable poses.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from calibration.errors import ZerocalError
from calibration.solver import CalibrationResult
from service import commands


def _six_floats(text: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.replace(" ", "").split(",") if v])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from exc
    if values.shape != (6,) or not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"need 6 comma-separated finite numbers, got {text!r}")
    return values


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="zerocal", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    solve = sub.add_parser("solve", help="identify joint offsets from contact samples")
    solve.add_argument("setup", type=Path, help="cell setup TOML")
    solve.add_argument("samples", type=Path, help="contact samples CSV")
    solve.add_argument("--json", action="store_true", help="print one JSON object")
    solve.add_argument("--q-noise", type=float, help="joint-reading noise [rad]")
    solve.add_argument("--p-noise", type=float, help="contact-height noise [m]")
    solve.add_argument(
        "--noise",
        choices=("uniform", "gauss"),
        default="uniform",
        help="noise levels are half-widths (uniform) or std (gauss)",
    )
    solve.add_argument(
        "--prior-offsets",
        type=_six_floats,
        metavar="O1,...,O6",
        help="start value and value kept for unidentifiable offsets [rad]",
    )
    solve.add_argument("--loss", choices=("cauchy", "huber", "linear"), default="cauchy")
    solve.add_argument("--export-urdf", type=Path, help="write the calibrated URDF here")
    solve.add_argument("--export-json", type=Path, help="write the offsets JSON here")

    synth = sub.add_parser("synth", help="write synthetic contacts with known offsets")
    synth.add_argument("setup", type=Path)
    synth.add_argument("--n", type=int, default=100, help="number of contacts")
    synth.add_argument(
        "--offsets",
        type=_six_floats,
        default=np.zeros(6),
        metavar="O1,...,O6",
        help="true offsets [rad]",
    )
    synth.add_argument("--q-noise", type=float, default=0.0, help="joint-reading noise [rad]")
    synth.add_argument("--p-noise", type=float, default=0.0, help="contact-height noise [m]")
    synth.add_argument("--noise", choices=("uniform", "gauss"), default="uniform")
    synth.add_argument("--cone", type=float, default=25.0, help="tool-axis cone [deg]")
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("-o", "--output", type=Path, required=True, help="samples CSV to write")
    return parser


def format_result(result: CalibrationResult, n_samples: int) -> str:
    """Return the human-readable table of a solve."""
    lines = [
        f"{'joint':>5} {'offset [rad]':>14} {'[deg]':>9} {'std [rad]':>11} identifiable",
    ]
    for j in range(6):
        ok = bool(result.identifiable[j])
        std = f"{result.std[j]:11.2e}" if ok else f"{'-':>11}"
        lines.append(
            f"{j + 1:>5} {result.offsets[j]:14.6f} {np.degrees(result.offsets[j]):9.4f} "
            f"{std} {'yes' if ok else 'no (held at prior)'}"
        )
    obs = result.observability
    lines += [
        "",
        f"contacts: {n_samples}, inliers: {int(result.inliers.sum())}, "
        f"outliers: {result.outliers.tolist() or 'none'}",
        f"residual RMS: {result.residual_rms_m * 1e3:.4f} mm, iterations: {result.iterations}"
        f"{'' if result.converged else ' (NOT converged)'}",
        f"observability: O1 {obs.o1:.4g}, O3 (min singular value) {obs.o3:.4g} m/rad, "
        f"O4 {obs.o4:.4g}, condition number {obs.condition_number:.4g}",
    ]
    for plane in result.planes:
        kind = "estimated" if plane.estimated else "known"
        lines.append(
            f"plane {plane.name} ({kind}): {plane.contacts} contacts, "
            f"residual RMS {plane.residual_rms_m * 1e3:.4f} mm"
        )
    lines += [f"note: {reason}" for reason in result.reasons]
    return "\n".join(lines)


def run(argv: Sequence[str] | None = None) -> int:
    """Run the command line ``argv`` and return the exit code."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "solve":
            outcome = commands.solve_files(
                args.setup,
                args.samples,
                q_noise=args.q_noise,
                p_noise=args.p_noise,
                noise=args.noise,
                prior_offsets=args.prior_offsets,
                loss=args.loss,
                export_urdf=args.export_urdf,
                export_json=args.export_json,
            )
            if args.json:
                print(json.dumps(outcome.result.to_json()))
            else:
                print(format_result(outcome.result, len(outcome.samples)))
        elif args.command == "synth":
            samples = commands.synth_file(
                args.setup,
                args.output,
                n=args.n,
                true_offsets=args.offsets,
                q_noise=args.q_noise,
                p_noise=args.p_noise,
                noise=args.noise,
                seed=args.seed,
                cone_deg=args.cone,
            )
            print(f"wrote {len(samples)} contacts to {args.output}")
    except ZerocalError as exc:
        print(f"zerocal {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except ValueError as exc:
        print(f"zerocal {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


def main() -> None:
    """Console entry point."""
    sys.exit(run())
