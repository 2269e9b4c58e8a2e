"""The demo shift's report: a timeline, the figures, a PNG plot, and the JSON of ``--json``.

Everything here reads a :class:`service.demo.shift.ShiftResult`; nothing runs the
service. Millimetres appear only in the text and the plot (the JSON keeps
the store's SI values beside ``threshold_mm``).
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from service.core.clock import iso_json
from service.demo.shift import ShiftResult

BAND_STDS = 2.0  # the estimate's band: mean +- 2 std


def report_json(result: ShiftResult) -> dict[str, Any]:
    """Return the shift as one JSON object (see ``zerocal demo --json`` in the README).

    Keys: ``jobs`` and ``runs`` (each with ``start`` and ``end``; jobs with
    ``id``, runs with ``id`` and ``kind``), ``knocks`` (emulated: ``time``,
    ``delta_rad``), ``flagged`` (when the monitor flagged a knock), the
    ``out_of_tolerance_fraction`` of production time, ``threshold_mm``,
    ``calibrations`` and ``checks`` (counts in the shift), ``versions``,
    ``alerts`` (each with ``time`` and ``reason``), ``suspect_jobs``, and
    ``figures`` (production and cell time [s], overlaps, the share of ticks
    with the truth inside the estimate's 2-std band).
    """
    spec = result.spec
    return {
        "seed": spec.seed,
        "start": iso_json(spec.start),
        "end": iso_json(spec.end),
        "jobs": [
            {
                "id": j["job"],
                "start": j["start"],
                "end": j["end"],
                "version": j["version"],
                "error_bound_m": j["error_bound_m"],
            }
            for j in result.jobs
        ],
        "runs": [
            {
                "id": r["run"],
                "kind": r["kind"],
                "start": r["started_at"],
                "end": r["ended_at"],
                "state": r["state"],
                "state_reason": r["state_reason"],
                "reason": r["reason"],
                "requested_by": r["requested_by"],
                "contacts": r["contacts"],
                "cell_time_s": r["cell_time_s"],
            }
            for r in result.runs
            if r["started_at"] is not None
        ],
        "knocks": [{"time": iso_json(t), "delta_rad": list(d)} for t, d in result.knocks],
        "flagged": [
            {"time": a["time"], "run": a["run"]} for a in result.alerts if a["kind"] == "knock"
        ],
        "out_of_tolerance_fraction": result.out_of_tolerance_fraction,
        "threshold_mm": spec.threshold_m * 1e3,
        "calibrations": result.calibrations,
        "checks": result.checks,
        "versions": [
            {
                "version": v["version"],
                "state": v["state"],
                "created_at": v["created_at"],
                "run": v["run"],
                "events": [
                    {"kind": e["kind"], "at": e["at"], "reason": e["reason"]} for e in v["events"]
                ],
            }
            for v in result.versions
        ],
        "alerts": [
            {"time": a["time"], "kind": a["kind"], "reason": a["reason"], "run": a["run"]}
            for a in result.alerts
        ],
        "suspect_jobs": [{"id": j["job"], "why": j["suspect"]} for j in result.suspect],
        "figures": {
            "production_s": result.production_s,
            "out_of_tolerance_s": result.out_of_tolerance_s,
            "cell_time_s": result.cell_time_s,
            "overlaps": result.overlaps,
            "truth_in_band": truth_in_band(result),
            "wall_s": result.wall_s,
        },
    }


def truth_in_band(result: ShiftResult) -> float:
    """Return the share of ticks with the true error within the estimate's 2-std band."""
    if not result.samples:
        return float("nan")
    inside = [abs(s.true_m - s.estimate_m) <= BAND_STDS * s.estimate_std_m for s in result.samples]
    return float(np.mean(inside))


def report_text(result: ShiftResult) -> str:
    """Return the human report: the timeline, then the figures and the suspect jobs."""
    spec = result.spec
    lines = [
        f"shift {_hm(spec.start)}-{_hm(spec.end)} UTC {spec.start.date()}, seed {spec.seed}: "
        f"{len(spec.jobs)} jobs, threshold {spec.threshold_m * 1e3:.2f} mm, risk {spec.risk:g}",
        "",
        "timeline",
    ]
    lines += [f"  {_hm(t)}  {what}" for t, what in _timeline(result)]
    figures = report_json(result)["figures"]
    lines += [
        "",
        f"out of tolerance: {result.out_of_tolerance_fraction:.2%} of production time "
        f"({result.out_of_tolerance_s / 60:.1f} of {result.production_s / 60:.0f} min)",
        f"runs in the shift: {result.checks} checks, {result.calibrations} calibrations, "
        f"{result.cell_time_s:.0f} s of cell time; {result.overlaps} overlaps with jobs",
        f"the truth inside the estimate's 2-std band at {figures['truth_in_band']:.0%} of ticks",
        "versions: "
        + ", ".join(f"{v['version']} ({v['state']})" for v in result.versions if v["version"]),
    ]
    if result.suspect:
        lines.append("suspect jobs (inspect their parts):")
        lines += [f"  {j['job']}: {j['suspect']}" for j in result.suspect]
    else:
        lines.append("suspect jobs: none")
    return "\n".join(lines) + "\n"


def _timeline(result: ShiftResult) -> list[tuple[datetime, str]]:
    """Return the shift's events in time order: jobs, runs, knocks, alerts."""
    events: list[tuple[datetime, str]] = []
    for job in result.jobs:
        bound = job["error_bound_m"]
        shown = "not recorded" if bound is None else f"bound {bound * 1e3:.3f} mm"
        start, end = _time(job["start"]), _time(job["end"])
        events.append((start, f"job {job['job']} until {_hm(end)} (v{job['version']}, {shown})"))
    for run in result.runs:
        if run["started_at"] is None:
            continue
        took = run["cell_time_s"]
        took_text = "" if took is None else f", {took:.0f} s"
        what = f"{run['kind']} run {run['run']}: {run['state']}{took_text}, {run['contacts']} "
        what += f"contacts; {run['state_reason'] or ''}"
        events.append((_time(run["started_at"]), what.strip()))
    for t, delta in result.knocks:
        joints = ", ".join(f"q{k + 1} {d * 1e3:+.1f} mrad" for k, d in enumerate(delta) if d)
        events.append((t, f"KNOCK (emulated, hidden from the service): {joints}"))
    for alert in result.alerts:
        events.append((_time(alert["time"]), f"alert {alert['kind']}: {alert['reason']}"))
    return sorted(events, key=lambda e: e[0])


def plot(result: ShiftResult, path: Path) -> Path:
    """Write the accuracy plot (PNG) to ``path``: truth, estimate band, threshold, jobs, runs."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    spec = result.spec
    hours = [(t - spec.start).total_seconds() / 3600 for t in result.truth_t]
    sample_h = np.array([(s.t - spec.start).total_seconds() / 3600 for s in result.samples])
    mean = np.array([s.estimate_m for s in result.samples]) * 1e3
    std = np.array([s.estimate_std_m for s in result.samples]) * 1e3
    fig, ax = plt.subplots(figsize=(11, 4.8), dpi=110)
    for job in spec.jobs:
        a, b = ((t - spec.start).total_seconds() / 3600 for t in (job.start, job.end))
        ax.axvspan(a, b, color="0.9", lw=0)
    ax.fill_between(
        sample_h,
        np.clip(mean - BAND_STDS * std, 0, None),
        mean + BAND_STDS * std,
        step="post",
        color="tab:blue",
        alpha=0.25,
        label="estimate +- 2 std",
    )
    ax.step(sample_h, mean, where="post", color="tab:blue", lw=1.2, label="estimated error")
    ax.plot(hours, result.truth_m * 1e3, color="black", lw=1.0, label="true error (emulator)")
    ax.axhline(spec.threshold_m * 1e3, color="tab:red", ls="--", lw=1, label="threshold")
    _mark_runs(ax, result)
    for t, _delta in result.knocks:
        ax.axvline((t - spec.start).total_seconds() / 3600, color="tab:orange", lw=1.5, ls=":")
    top = max(float(np.max(result.truth_m)) * 1e3, spec.threshold_m * 2e3) * 1.1
    ax.set_ylim(0, min(top, 5 * spec.threshold_m * 1e3))
    ax.set_xlim(0, spec.hours)
    ax.set_xlabel(f"hours since {_hm(spec.start)} UTC (grey: production jobs)")
    ax.set_ylabel("RMS TCP error over the working volume [mm]")
    ax.set_title(
        f"zerocal demo shift (seed {spec.seed}): {result.checks} checks, "
        f"{result.calibrations} calibrations, out of tolerance "
        f"{result.out_of_tolerance_fraction:.2%} of production time"
    )
    ax.legend(loc="upper left", fontsize=8, ncols=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _mark_runs(ax: Any, result: ShiftResult) -> None:
    """Mark checks (green ticks), calibrations (purple lines) and the knocks flagged (red x)."""
    spec = result.spec
    first = {"check": True, "calibration": True}
    for run in result.runs:
        if run["started_at"] is None or _time(run["started_at"]) < spec.start:
            continue
        at = (_time(run["started_at"]) - spec.start).total_seconds() / 3600
        kind = run["kind"]
        label = None
        if first.get(kind):
            label, first[kind] = f"{kind}s", False
        if kind == "calibration":
            ax.axvline(at, color="tab:purple", lw=1.2, label=label)
        else:
            low = 0.02 * spec.threshold_m * 1e3
            ax.plot([at], [low], "|", color="tab:green", ms=14, label=label)
    for alert in result.alerts:
        if alert["kind"] == "knock":
            at = (_time(alert["time"]) - spec.start).total_seconds() / 3600
            ax.plot([at], [spec.threshold_m * 1e3], "x", color="tab:red", ms=9, mew=2)


def _time(text: str) -> datetime:
    return datetime.fromisoformat(text)


def _hm(t: datetime) -> str:
    return t.strftime("%H:%M:%S")
