"""Human-readable output of the zerocal commands (the tables the CLI prints without --json)."""

from __future__ import annotations

import numpy as np

from calibration.design.advise import Advice
from calibration.identify.solver import CalibrationResult
from calibration.identify.study import PAPER_P_NOISE, PAPER_Q_NOISE, PAPER_TABLE1
from service.commands.cell import CalibrateOutcome, ProbeOutcome
from service.commands.files import ControllerModelOutcome, PlanOutcome, SynthOutcome
from service.commands.store import SchemaStatus
from service.commands.study import StudyOutcome


def format_synth(outcome: SynthOutcome) -> str:
    """Return the one-line summary of a synth."""
    return f"wrote {outcome.contacts} contacts to {outcome.output}"


def format_probe(outcome: ProbeOutcome) -> str:
    """Return the summary of a probing run: contacts written, failed poses and why."""
    result = outcome.result
    lines = [
        f"wrote {len(result)} contacts to {outcome.output}; "
        f"{len(result.failures)} poses failed; "
        f"cell time {np.nansum(result.cell_time):.1f} s "
        f"({np.nanmean(result.cell_time):.2f} s per contact)"
    ]
    lines += [f"  pose {failure.pose_index}: {failure.error}" for failure in result.failures]
    if outcome.skipped_summary:  # asked for more than the cell could reach: say so
        lines.append(outcome.skipped_summary)
    return "\n".join(lines)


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


def format_advice(advice: Advice) -> str:
    """Return the human-readable advice."""
    ok = [str(j + 1) for j in range(6) if advice.identifiable[j]]
    lines = [f"identifiable offsets: joints {', '.join(ok) or 'none'}"]
    lines += [f"  {reason}" for reason in advice.reasons]
    lines.append("")
    lines.append(
        f"{'contacts':>8} {'random rad':>11} {'chosen rad':>11} {'random TCP mm':>14} "
        f"{'chosen TCP mm':>14}"
    )
    for p in advice.predictions:
        lines.append(
            f"{p.contacts:>8} {p.random_rms_rad:>11.5f} {p.chosen_rms_rad:>11.5f} "
            f"{p.random_tcp_m * 1e3:>14.3f} {p.chosen_tcp_m * 1e3:>14.3f}"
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
    return "\n".join(lines)


def format_calibration(outcome: CalibrateOutcome) -> str:
    """Return the end-to-end report: estimate beside the hidden truth, TCP error."""
    result, truth = outcome.calibration, outcome.true_offsets
    lines = [
        f"{'joint':>5} {'identified [rad]':>17} {'true [rad]':>11} {'error [rad]':>12} "
        f"{'std [rad]':>10}"
    ]
    for j in range(6):
        ok = bool(result.identifiable[j])
        err = f"{result.offsets[j] - truth[j]:12.2e}" if ok else f"{'held':>12}"
        std = f"{result.std[j]:10.2e}" if ok else f"{'-':>10}"
        lines.append(f"{j + 1:>5} {result.offsets[j]:17.6f} {truth[j]:11.6f} {err} {std}")
    probe = outcome.probe.result
    lines += [
        "",
        f"contacts: {len(probe)} ({len(probe.failures)} poses failed), "
        f"cell time {np.nansum(probe.cell_time):.1f} s, "
        f"emulation {outcome.probe.wall_s:.1f} s wall",
        f"residual RMS: {result.residual_rms_m * 1e6:.2f} um, outliers: "
        f"{result.outliers.tolist() or 'none'}",
        f"TCP error over the workspace: {outcome.tcp_error_before_m * 1e3:.3f} mm RMS before, "
        f"{outcome.tcp_error_after_m * 1e3:.4f} mm after",
    ]
    if outcome.probe.skipped_summary:
        lines.append(outcome.probe.skipped_summary)
    lines += [f"note: {reason}" for reason in result.reasons]
    lines += format_verdict(result)
    return "\n".join(lines)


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
    lines += format_verdict(result)
    return "\n".join(lines)


def format_verdict(result: CalibrationResult) -> list[str]:
    """Return the verdict lines: ``verdict: ok``, or why the result is not trustworthy."""
    verdict = result.verdict
    if verdict.ok:
        return ["verdict: ok"]
    return ["verdict: NOT trustworthy", *(f"  {reason}" for reason in verdict.reasons)]


def format_study(outcome: StudyOutcome) -> str:
    """Return Table 1 beside the paper's values and their ratio."""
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


def format_schema(status: SchemaStatus) -> str:
    """Return where the database's schema stands, and what an upgrade changed."""
    now = status.revision or "empty (no schema)"
    line = f"{status.url}: revision {now}"
    if status.before != status.revision:
        line += f" (upgraded from {status.before or 'empty'})"
    if status.up_to_date:
        return line + ", up to date"
    return line + f"; this zerocal's revision is {status.head}: run zerocal db upgrade"
