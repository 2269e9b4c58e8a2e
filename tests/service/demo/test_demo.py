"""``zerocal demo``: a shift served by the whole service on the emulated clock, and its report.

One real 2-hour shift (MuJoCo arm, SQLite store, the real daemon) with a knock
of the setup's own at 1 h, run once for the module through ``service.cli.main.run``;
the report it prints is compared with the store it leaves. The refusals need
no shift.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import select

from service.cli import main as cli
from service.cli.demo import load_demo_plan
from service.commands.robot import robot_runs
from service.demo.shift import demo_data
from service.runs.context import open_store
from service.store import registry
from service.store.models import OffsetVersion

KNOCK = "knocks = [{time = 3600.0, delta = [0.0, 0.0, 0.005, 0.0, 0.0, 0.0]}]"


@pytest.fixture(scope="module")
def shift(tmp_path_factory) -> tuple[Path, dict, str]:
    folder = tmp_path_factory.mktemp("demo")
    cell = demo_data("cell.toml").read_text(encoding="utf-8")
    knock_line = next(line for line in cell.splitlines() if line.startswith("knocks"))
    setup = folder / "cell.toml"
    setup.write_text(cell.replace(knock_line, KNOCK), encoding="utf-8")
    out = folder / "out"
    code = cli.run(["demo", "--setup", str(setup), "--hours", "2", "--seed", "3", "--json",
                    "-o", str(out)])  # fmt: skip
    assert code == 0
    return out, json.loads((out / "report.json").read_text(encoding="utf-8")), str(setup)


def test_the_report_has_every_key_and_its_runs_are_the_store_s(shift):
    out, doc, _ = shift
    for key in ("jobs", "runs", "knocks", "flagged", "out_of_tolerance_fraction", "threshold_mm",
                "calibrations", "checks", "versions", "alerts"):  # fmt: skip
        assert key in doc
    assert doc["threshold_mm"] == 0.5
    assert 0.0 <= doc["out_of_tolerance_fraction"] <= 1.0
    with open_store(f"sqlite:///{out / 'zerocal.db'}", environ={}, config={}) as store:
        stored = [r for r in robot_runs(store, "cell1") if r.started_at is not None]
        with store.sessions() as session:
            versions = session.scalars(select(OffsetVersion.version)).all()
            active = registry.active_version(session, "cell1").version
    assert sorted(r["id"] for r in doc["runs"]) == sorted(r.id for r in stored)
    assert sorted(v["version"] for v in doc["versions"]) == sorted(versions)
    assert [v["version"] for v in doc["versions"] if v["state"] == "active"] == [active]
    shift_start = datetime.fromisoformat(doc["start"])
    in_shift = [r for r in doc["runs"] if datetime.fromisoformat(r["start"]) >= shift_start]
    assert doc["calibrations"] == sum(r["kind"] == "calibration" for r in in_shift)
    assert doc["checks"] == sum(r["kind"] == "check" for r in in_shift)
    assert (out / "accuracy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / "plan.json").read_text(encoding="utf-8"))["robot"] == "cell1"


def test_no_run_overlaps_a_job_and_every_started_job_is_traced(shift):
    _, doc, _ = shift
    jobs = [(datetime.fromisoformat(j["start"]), datetime.fromisoformat(j["end"])) for j in
            doc["jobs"]]  # fmt: skip
    assert jobs
    for run in doc["runs"]:
        start, end = datetime.fromisoformat(run["start"]), datetime.fromisoformat(run["end"])
        assert all(end <= a or start >= b for a, b in jobs), run
    assert doc["figures"]["overlaps"] == 0
    assert all(j["version"] is not None for j in doc["jobs"])  # each started in the shift


def test_the_clock_follows_the_arm_during_runs(shift):
    # A run lasts as long as its arm moved (the cell time the emulator measured).
    _, doc, _ = shift
    for run in doc["runs"]:
        if run["state"] in ("succeeded", "rejected"):
            took = datetime.fromisoformat(run["end"]) - datetime.fromisoformat(run["start"])
            assert took.total_seconds() == pytest.approx(run["cell_time_s"], abs=0.5), run


def test_the_setup_s_knock_is_in_the_report_at_its_time(shift):
    _, doc, _ = shift
    (knock,) = doc["knocks"]
    start = datetime.fromisoformat(doc["start"])
    after = (datetime.fromisoformat(knock["time"]) - start).total_seconds()
    assert after == pytest.approx(3600.0, abs=1.0)
    assert knock["delta_rad"] == [0.0, 0.0, 0.005, 0.0, 0.0, 0.0]


def test_relative_plan_times_count_from_the_demo_s_start(tmp_path):
    start = datetime(2026, 12, 19, 6, 0, tzinfo=UTC)
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({
        "robot": "my-cell",
        "horizon": {"start": "+0:00", "end": "+3:00"},
        "jobs": [{"id": "A", "start": "+0:10", "end": "+1:00:30"},
                 {"id": "B", "start": "+1:30", "end": "+2:45"}],
    }), encoding="utf-8")  # fmt: skip
    parsed = load_demo_plan(plan, start)
    assert parsed.robot == "cell1"
    assert parsed.horizon_end == start + timedelta(hours=3)
    assert [(j.id, j.start, j.end) for j in parsed.jobs] == [
        ("A", start + timedelta(minutes=10), start + timedelta(hours=1, seconds=30)),
        ("B", start + timedelta(minutes=90), start + timedelta(minutes=165)),
    ]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--hours", "0"], "--hours: a shift lasts (0, 168] hours"),
        (["--seed", "-1"], "--seed: must be a non-negative integer"),
        (["--plan", "PLAN", "--hours", "2"], "the plan's horizon sets the shift's length"),
        (["--plan", "BAD"], "jobs 'A' and 'B' overlap"),
        (["-o", "USED"], "zerocal.db exists: a shift starts from an empty store"),
    ],
)
def test_bad_input_is_refused_with_exit_2_naming_it(tmp_path, capsys, argv, message):
    good = {"robot": "x", "horizon": {"start": "+0:00", "end": "+2:00"},
            "jobs": [{"id": "A", "start": "+0:10", "end": "+0:50"}]}  # fmt: skip
    bad = {**good, "jobs": [*good["jobs"], {"id": "B", "start": "+0:40", "end": "+1:00"}]}
    (tmp_path / "plan.json").write_text(json.dumps(good), encoding="utf-8")
    (tmp_path / "bad.json").write_text(json.dumps(bad), encoding="utf-8")
    used = tmp_path / "used"
    used.mkdir()
    (used / "zerocal.db").write_bytes(b"")
    names = {"PLAN": str(tmp_path / "plan.json"), "BAD": str(tmp_path / "bad.json"),
             "USED": str(used)}  # fmt: skip
    args = [names.get(a, a) for a in argv]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "out")]
    assert cli.run(["demo", *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "zerocal.db").exists()
