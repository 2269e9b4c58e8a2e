"""``zerocal solve|synth|plan|advise|ur-model``: the commands on files, options and output.

Each reads a setup (and samples, or a controller) and writes a file: the
offsets, synthetic contacts, designed poses, a controller's own kinematics;
``advise`` writes nothing and says what the setup can identify. The work is
in :mod:`service.commands.files`, imported when a command runs.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from calibration.identify.bounds import P_STD_RANGE_M, Q_STD_RANGE_RAD
from calibration.models.ur_dh import BUILTIN_MODELS
from service.cli.console import Console
from service.cli.options import (
    MAX_CELL_CONTACTS,
    MAX_CONE_DEG,
    MAX_PLAN_POOL,
    MAX_SYNTH_CONTACTS,
    MAX_TIMEOUT_S,
    AddCommand,
    count,
    in_range,
    json_option,
    model_option,
    output_option,
    parent,
    seed_option,
    setup_option,
    six_offsets,
    true_offsets_option,
)
from service.drivers.ur_primary_defaults import DEFAULT_TIMEOUT_S, PRIMARY_PORT

if TYPE_CHECKING:
    from calibration.design.advise import Advice
    from calibration.design.model_advice import ModelAdvice, ParameterClass
    from calibration.identify.solver import CalibrationResult
    from service.commands.files import ControllerModelOutcome, PlanOutcome, SynthOutcome

# Noise levels outside the noise model's plausible range are typing slips, not
# noise (calibration.identify.bounds says why); checked here too so that the message
# names the option. synth alone also takes 0: exact data.
Q_NOISE_RANGE = Q_STD_RANGE_RAD
P_NOISE_RANGE = P_STD_RANGE_M
PAPER_NOISE = ("0.0005", "0.001")  # Lind (2012): +-0.0005 rad, +-0.001 m, uniform


def _noise(
    q_default: str | None, p_default: str | None, *, zero: bool = False, note: str = ""
) -> argparse.ArgumentParser:
    options = parent()
    group = options.add_argument_group("noise model" + (f" ({note})" if note else ""))
    group.add_argument(
        "--q-noise",
        type=in_range(*Q_NOISE_RANGE, "rad", zero=zero),
        default=q_default,
        metavar="RAD",
        help="joint-reading noise [rad]",
    )
    group.add_argument(
        "--p-noise",
        type=in_range(*P_NOISE_RANGE, "m", zero=zero),
        default=p_default,
        metavar="M",
        help="contact-height noise [m]",
    )
    group.add_argument(
        "--noise",
        choices=("uniform", "gauss"),
        default="uniform",
        help="the levels are half-widths of a uniform noise, or standard deviations",
    )
    return options


# ``zerocal solve``


def add_solve_command(command: AddCommand) -> None:
    """Add ``zerocal solve``."""
    solve = command(
        "solve",
        "identify the arm's kinematic model (joint offsets and more) from contact samples",
        setup_option(),
        _noise(None, None, note="default: none, the scale is estimated from the residuals"),
        model_option(),
        json_option(),
        handler=_solve,
    )
    solve.add_argument("samples", type=Path, metavar="SAMPLES", help="contact samples (CSV)")
    solve.add_argument(
        "--prior-offsets",
        type=six_offsets,
        metavar="O1,...,O6",
        help="start value, and value kept for unidentifiable offsets [rad] (default: 0)",
    )
    solve.add_argument(
        "--loss",
        choices=("cauchy", "huber", "linear"),
        default="cauchy",
        help="robust loss against outliers (linear: plain least squares)",
    )
    solve.add_argument("--export-urdf", type=Path, metavar="FILE", help="write the calibrated URDF")
    solve.add_argument("--export-json", type=Path, metavar="FILE", help="write the offsets JSON")
    solve.add_argument(
        "--export-ur-calibration",
        type=Path,
        metavar="FILE",
        help="write the model as a UR controller's calibration.conf (DH deltas fitted to it; "
        "the fit is printed); refused for an arm that is not a UR",
    )
    solve.add_argument(
        "--export-anyway",
        action="store_true",
        help="export even a result whose verdict is not ok (the exit code is still 9)",
    )


def _solve(args: argparse.Namespace, console: Console) -> bool:
    from service.commands import files

    outcome = files.solve_files(
        args.setup,
        args.samples,
        q_noise=args.q_noise,
        p_noise=args.p_noise,
        noise=args.noise,
        prior_offsets=args.prior_offsets,
        loss=args.loss,
        model=args.model,
        max_tcp_error_m=args.max_tcp_error,
        export_urdf=args.export_urdf,
        export_json=args.export_json,
        export_ur=args.export_ur_calibration,
        export_anyway=args.export_anyway,
    )
    if args.json:
        out = outcome.result.to_json()
        if outcome.ur is not None:
            out["ur_calibration"] = outcome.ur.to_json()
        console.json(out)
    else:
        text = format_result(outcome.result, len(outcome.samples))
        if outcome.ur is not None:
            text += "\n" + outcome.ur.fit_summary()
        console.result(text)
    return trusted(console, outcome.result, bool(outcome.exported))


def format_result(result: CalibrationResult, n_samples: int) -> str:
    """Return the human-readable table of a solve."""
    import numpy as np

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
    lines += format_model(result)
    lines += [f"note: {reason}" for reason in result.reasons]
    lines += format_verdict(result)
    return "\n".join(lines)


def format_verdict(result: CalibrationResult) -> list[str]:
    """Return the verdict lines: ``verdict: ok``, or why the result is not trustworthy."""
    verdict = result.verdict
    if verdict.ok:
        return ["verdict: ok"]
    return ["verdict: NOT trustworthy", *(f"  {reason}" for reason in verdict.reasons)]


def format_model(result: CalibrationResult) -> list[str]:
    """Return the lines on the model level: why it was chosen, what the prior holds, the bound."""
    model = result.model
    if model is None:
        return []
    if model.chosen_by == "auto":
        scores = ", ".join(
            f"{s.level} {s.score:.3g}" if s.folds else f"{s.level} (not scored: {s.error})"
            for s in model.scores
        )
        why = f"chosen by held-out contacts (score, 1 = at the noise: {scores})"
    else:
        why = "as requested"
    lines = [
        f"model: {model.level}, {why}",
        f"predicted TCP error over the working volume: {model.tcp_error_predicted_m * 1e3:.3f} "
        f"mm RMS, {model.tcp_error_predicted_max_m * 1e3:.3f} mm at worst",
    ]
    if model.held_by_prior:
        lines.append(
            f"held by the prior, not seen by the contacts ({len(model.held_by_prior)}): "
            + ", ".join(model.held_by_prior)
        )
    return lines


def trusted(console: Console, result: CalibrationResult, exported: bool) -> bool:
    """Return whether ``result`` can be trusted, after saying why not when it cannot (exit 9)."""
    if result.verdict.ok:
        return True
    note = "exported anyway (--export-anyway)" if exported else "nothing exported"
    console.error("result not trustworthy", "; ".join(result.verdict.reasons) + f"; {note}")
    return False


# ``zerocal synth``


def add_synth_command(command: AddCommand) -> None:
    """Add ``zerocal synth``."""
    synth = command(
        "synth",
        "write synthetic contacts with known offsets",
        setup_option(),
        true_offsets_option("0,0,0,0,0,0", "the offsets the contacts are made with"),
        _noise("0", "0", zero=True, note="default: exact data"),
        seed_option(0),
        output_option("samples CSV"),
        json_option(),
        handler=_synth,
    )
    synth.add_argument(
        "-n",
        "--count",
        type=count(MAX_SYNTH_CONTACTS),
        default=100,
        help=f"number of contacts (at most {MAX_SYNTH_CONTACTS:,})",
    )
    synth.add_argument(
        "--cone",
        # The sampler's own range, [0, 80) deg: wider tilts leave no stand-off.
        type=in_range(0.1, MAX_CONE_DEG, "deg"),
        default=25.0,
        metavar="DEG",
        help="largest tilt of the tool axis from the plate normal [deg]",
    )


def _synth(args: argparse.Namespace, console: Console) -> bool:
    from service.commands import files

    outcome = files.synth_file(
        args.setup,
        args.output,
        n=args.count,
        true_offsets=args.true_offsets,
        q_noise=args.q_noise,
        p_noise=args.p_noise,
        noise=args.noise,
        seed=args.seed,
        cone_deg=args.cone,
    )
    console.show(args.json, outcome.to_json(), format_synth(outcome))
    return True


def format_synth(outcome: SynthOutcome) -> str:
    """Return the one-line summary of a synth."""
    return f"wrote {outcome.contacts} contacts to {outcome.output}"


# ``zerocal plan``


def add_plan_command(command: AddCommand) -> None:
    """Add ``zerocal plan``."""
    plan = command(
        "plan",
        "choose contact poses by optimal experiment design",
        setup_option(),
        _noise(*PAPER_NOISE, note="default: the paper's +-0.0005 rad, +-0.001 m uniform"),
        seed_option(0),
        output_option("poses CSV"),
        json_option(),
        handler=_plan,
    )
    plan.add_argument(
        "-n",
        "--count",
        type=count(MAX_CELL_CONTACTS),
        default=30,
        help=f"number of contact poses (at most {MAX_CELL_CONTACTS:,})",
    )
    plan.add_argument(
        "--criterion",
        choices=("A", "D", "E"),
        default="A",
        help="A: mean squared error, D: determinant, E: smallest singular value",
    )
    plan.add_argument(
        "--pool",
        type=count(MAX_PLAN_POOL),
        default=5000,
        help=f"random candidate poses to choose from (at most {MAX_PLAN_POOL:,})",
    )
    plan.add_argument(
        "--budget-s",
        type=in_range(1.0, 1e6, "s"),
        metavar="S",
        help="cell time the run may take [s]; --count is then the most poses",
    )


def _plan(args: argparse.Namespace, console: Console) -> bool:
    from service.commands import files

    outcome = files.plan_file(
        args.setup,
        args.output,
        n=args.count,
        criterion=args.criterion,
        seed=args.seed,
        pool=args.pool,
        q_noise=args.q_noise,
        p_noise=args.p_noise,
        noise=args.noise,
        budget_s=args.budget_s,
    )
    console.show(args.json, outcome.to_json(), format_plan(outcome))
    return True


def format_plan(outcome: PlanOutcome) -> str:
    """Return the human-readable summary of a plan."""
    design = outcome.design
    lines = [f"wrote {len(design.poses)} poses ({design.criterion}-optimal) to {outcome.output}"]
    lines.append(f"{'joint':>5} {'predicted std [rad]':>20}")
    for j in range(6):
        std = design.std[j]
        lines.append(
            f"{j + 1:>5} {std:20.2e}"
            if design.identifiable[j]
            else f"{j + 1:>5} {'not identifiable':>20}"
        )
    lines.append(f"predicted RMS offset error: {design.rms_error:.5f} rad")
    lines.append(f"predicted TCP error over the workspace: {outcome.tcp_error_m * 1e3:.3f} mm RMS")
    lines.append(
        f"estimated cell time: {design.cell_time_s:.0f} s "
        f"(tour: {design.transit_rad:.1f} rad of largest-joint travel)"
    )
    if outcome.skipped_summary:
        lines.append(f"candidate pool: {outcome.skipped_summary}")
    return "\n".join(lines)


# ``zerocal advise``


# The model levels advise speaks of: calibration.identify.levels.LEVELS, here
# without importing numpy at start-up (tests/service/cli/test_cli_design.py
# checks that they agree).
ADVISE_LEVELS = ("offsets", "lengths", "geometric")


def add_advise_command(command: AddCommand) -> None:
    """Add ``zerocal advise``."""
    advise = command(
        "advise",
        "say what a setup can identify, how well, and what would help",
        setup_option(),
        _noise(
            None,
            None,
            note="default: the paper's +-0.0005 rad, +-0.001 m uniform for the offsets, a "
            "calibrated cell's 1.2e-5 rad and 5e-6 m std for --model; given, both take them",
        ),
        seed_option(0),
        json_option(),
        handler=_advise,
    )
    advise.add_argument(
        "--model",
        choices=ADVISE_LEVELS,
        default="geometric",
        help="the model level to advise for beyond the offsets: what the setup identifies of "
        "its parameters, what the prior holds, what to add (default geometric)",
    )


def _advise(args: argparse.Namespace, console: Console) -> bool:
    from service.commands import files

    advice = files.advise_file(
        args.setup,
        seed=args.seed,
        q_noise=args.q_noise,
        p_noise=args.p_noise,
        noise=args.noise,
        model=args.model,
    )
    console.show(args.json, advice.to_json(), format_advice(advice))
    return True


def format_advice(advice: Advice) -> str:
    """Return the human-readable advice: the offsets', then the model level's."""
    ok = [str(j + 1) for j in range(6) if advice.identifiable[j]]
    lines = [f"identifiable offsets: joints {', '.join(ok) or 'none'}"]
    lines += [f"  {reason}" for reason in advice.reasons]
    lines.append("")
    lines.append(
        f"{'contacts':>8} {'random rad':>11} {'chosen rad':>11} {'random TCP mm':>14} "
        f"{'chosen TCP mm':>14}"
    )
    for p in advice.predictions:
        random_rad = "-" if math.isnan(p.random_rms_rad) else f"{p.random_rms_rad:.5f}"
        random_mm = "-" if math.isnan(p.random_tcp_m) else f"{p.random_tcp_m * 1e3:.3f}"
        lines.append(
            f"{p.contacts:>8} {random_rad:>11} {p.chosen_rms_rad:>11.5f} "
            f"{random_mm:>14} {p.chosen_tcp_m * 1e3:>14.3f}"
        )
    lines.append("")
    lines.append("what would help (30 chosen contacts):")
    for sug in advice.suggestions:
        if sug.chosen_rms_rad is None or sug.chosen_tcp_m is None:
            lines.append(f"  {sug.change}")
            continue
        joints = ", ".join(str(j + 1) for j in range(6) if sug.identifiable[j])
        lines.append(
            f"  {sug.change}: joints {joints} identifiable, "
            f"{sug.chosen_rms_rad:.5f} rad, TCP {sug.chosen_tcp_m * 1e3:.3f} mm"
        )
    lines.append("")
    lines.append(f"note: {advice.to_json()['note']}")
    if advice.model is not None:
        lines.append("")
        lines += format_model_advice(advice.model)
    return "\n".join(lines)


def format_model_advice(model: ModelAdvice) -> list[str]:
    """Return the lines of a model level's advice: per class, the unseen motions, forecasts."""
    lines = [
        f"model {model.level} (contacts of {model.noise.q_std:.3g} rad and "
        f"{model.noise.p_std * 1e3:.3g} mm std): {model.contacts} chosen contacts identify "
        f"{model.identified} of its {model.parameters} parameters; predicted TCP error "
        f"{model.tcp_error_m * 1e3:.3f} mm RMS (max {model.tcp_error_max_m * 1e3:.3f} mm) over "
        "the working volume"
    ]
    for cls in model.classes:
        if not cls.held_by_prior:
            lines.append(f"  {cls.name}: all {cls.size} identified")
            continue
        seen = (
            f"{len(cls.identified)} of {cls.size} identified ({', '.join(cls.identified)})"
            if cls.identified
            else f"none of {cls.size} identified"
        )
        lines.append(f"  {cls.name}: {seen}; the prior holds {_held(cls)}")
    if model.motions:
        lines.append("what plates cannot see, on this setup:")
    for motion in model.motions:
        prior = _amount(motion.prior_std, motion.unit)
        std = f"std {_amount(motion.std, motion.unit)}, prior {prior}"
        judged = f"seen ({std})" if motion.seen else f"not seen, the prior holds it ({std})"
        lines.append(f"  {motion.name}: {judged}, {motion.tcp_m * 1e3:.3f} mm at the TCP")
    lines.append("")
    lines.append(
        f"{'contacts':>8} {'identified':>11} {'random TCP mm':>14} {'chosen TCP mm':>14} "
        f"{'chosen max mm':>14}"
    )
    for f in model.forecasts:
        random_mm = "-" if f.random_tcp_m is None else f"{f.random_tcp_m * 1e3:.3f}"
        lines.append(
            f"{f.contacts:>8} {f.identified:>11} {random_mm:>14} {f.chosen_tcp_m * 1e3:>14.3f} "
            f"{f.chosen_tcp_max_m * 1e3:>14.3f}"
        )
    lines.append("")
    lines.append(
        f"what would help the {model.level} model ({model.contacts} chosen contacts; now "
        f"{model.identified} identified, TCP {model.tcp_error_m * 1e3:.3f} mm):"
    )
    if not model.suggestions:
        lines.append("  none of the changes advise tries applies to this setup")
    for sug in model.suggestions:
        if sug.identified is None or sug.tcp_error_m is None:
            lines.append(f"  {sug.change}: {sug.detail}")
            continue
        gains = "; ".join(sug.gains) or "identifies nothing more"
        lines.append(
            f"  {sug.change}: {gains}; {model.identified} -> {sug.identified} identified, "
            f"predicted TCP error {model.tcp_error_m * 1e3:.3f} -> {sug.tcp_error_m * 1e3:.3f} mm"
        )
    lines.append("")
    lines.append(f"note: {model.to_json()['note']}")
    return lines


def _held(cls: ParameterClass) -> str:
    """Return the held parameters of a class with their prior std: ``dx, dy (0.25 mm), ...``."""
    groups: list[tuple[str, list[str]]] = []
    for name, std, unit in zip(cls.held_by_prior, cls.prior_std, cls.units, strict=True):
        amount = _amount(std, unit)
        if groups and groups[-1][0] == amount:
            groups[-1][1].append(name)
        else:
            groups.append((amount, [name]))
    return ", ".join(f"{', '.join(names)} ({amount})" for amount, names in groups)


def _amount(value: float, unit: str) -> str:
    """Return an SI amount in the command line's units: mm, mrad, ppm of scale."""
    if unit == "m":
        return f"{value * 1e3:.3g} mm"
    if unit == "rad":
        return f"{value * 1e3:.3g} mrad"
    return f"{value * 1e6:.3g} ppm"


# ``zerocal ur-model``


def add_ur_model_command(command: AddCommand) -> None:
    """Add ``zerocal ur-model``."""
    ur_model = command(
        "ur-model",
        "write a UR controller's own calibrated kinematics as a URDF",
        output_option("URDF"),
        json_option(),
        handler=_ur_model,
    )
    ur_model.add_argument("host", metavar="HOST", help="controller address (primary interface)")
    ur_model.add_argument(
        "--family",
        required=True,
        choices=BUILTIN_MODELS,
        help="the arm's model: joint limits, names, and the nominal the kinematics are checked on",
    )
    ur_model.add_argument(
        "--port", type=count(65535), default=PRIMARY_PORT, help="primary interface TCP port"
    )
    ur_model.add_argument(
        "--timeout",
        type=in_range(0.01, MAX_TIMEOUT_S, "s"),
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help="deadline for the whole read [s]",
    )


def _ur_model(args: argparse.Namespace, console: Console) -> bool:
    from service.commands import files

    outcome = files.ur_model_file(
        args.host, args.family, args.output, port=args.port, timeout=args.timeout
    )
    console.show(args.json, outcome.to_json(), format_ur_model(outcome))
    return True


def format_ur_model(outcome: ControllerModelOutcome) -> str:
    """Return the controller's DH table and how far it is from the nominal family."""
    kin = outcome.kinematics
    lines = [
        f"wrote {outcome.output}: {outcome.family} kinematics of {outcome.host} "
        f"(calibration status {kin.calibration_status})"
    ]
    for name, values in (("theta", kin.theta), ("a", kin.a), ("d", kin.d), ("alpha", kin.alpha)):
        lines.append(f"  {name:>5}: " + " ".join(f"{v:12.6f}" for v in values))
    lines.append(
        f"flange differs from the nominal {outcome.family} by up to "
        f"{outcome.deviation_m * 1e3:.3f} mm over the workspace"
    )
    return "\n".join(lines)
