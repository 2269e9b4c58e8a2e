"""``zerocal robot ...`` end to end: a session from add to rollback, a knock, the history.

Most tests call :func:`service.cli.main.run` in-process on a real SQLite file; one
session runs on both backends (the store's ``database_url`` fixture: a SQLite
file and a fresh database on the real PostgreSQL), and one runs the installed
script as a process. A calibration takes seconds, so a calibrated store is
built once per module and copied for each test that needs one: the tests do
not depend on each other or on their order.

The refusals with their exit codes, and the help of every subcommand, are in
``test_cli_robot_errors.py``.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy.orm import Session

from calibration.io.export import calibrated_urdf
from calibration.io.setup import load_setup
from service.cli.main import run
from service.store import registry
from service.store.engine import make_engine
from service.store.history import add_estimates
from tests.service.store.conftest import database_url, fresh_postgres_url  # the store's backends
from tests.support.paths import ROOT

__all__ = ["CELL", "Cli", "Ran", "database_url", "fresh_postgres_url", "script", "strict_json"]

ROOT = ROOT
CELL = ROOT / "examples" / "cell.toml"
EXE = Path(sys.executable).parent / "zerocal"
GUARD_S = 300  # only so a broken build cannot hang the suite; never a speed check
TRUTH = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])  # the emulated arm's offsets
TRUTH_ARG = ",".join(str(v) for v in TRUTH)
# The emulated arm drifts slowly and the solve has noise: the recovered offsets
# have a std of some 0.02-0.08 mrad (the calibration prints it), so 0.5 mrad is
# several sigma plus the drift of a minute, yet a tenth of the smallest offset.
RECOVERY_TOL_RAD = 5e-4
VERSION_KEYS = {
    "version",
    "state",
    "active",
    "level",
    "offsets",
    "std",
    "frame_errors",
    "compliance",
    "hash",
    "created_at",
    "run",
}
STATES = {"candidate", "active", "superseded", "rejected", "parked"}
RUN_COLUMNS = (
    "run kind state phase requested_by requester reason state_reason created_at started_at "
    "ended_at cell_time_s contacts"
).split()
BUCKET_COLUMNS = "start end n tcp_error_mean_m tcp_error_max_m tcp_error_std_m last_t".split()


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"not strict JSON: {name}")


def strict_json(text: str) -> Any:
    """Return the one JSON document of ``text`` (one line); NaN or Infinity fail."""
    assert text.endswith("\n") and text.count("\n") == 1, f"not one line of JSON: {text!r}"
    return json.loads(text, parse_constant=_refuse_constant)


@dataclass(frozen=True)
class Ran:
    """The exit code and the two streams of one ``zerocal`` command."""

    code: int
    out: str
    err: str

    def json(self) -> Any:
        """Return stdout as strict JSON, after checking the command succeeded."""
        assert self.code == 0, self.err
        return strict_json(self.out)


@dataclass(frozen=True)
class Cli:
    """``zerocal robot ...`` in-process on one store, with stdout and stderr captured."""

    url: str
    capsys: pytest.CaptureFixture[str]

    def __call__(self, *argv: str) -> Ran:
        """Run ``zerocal robot ARGV --database-url URL``; argparse's exits are caught."""
        self.capsys.readouterr()
        try:
            code = run(["robot", *argv, "--database-url", self.url])
        except SystemExit as exc:  # argparse: usage errors (2) and --help (0)
            code = int(exc.code or 0)
        out, err = self.capsys.readouterr()
        return Ran(code, out, err)


@pytest.fixture(autouse=True)
def _no_store_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ZEROCAL_DATABASE_URL", raising=False)


@pytest.fixture(scope="module")
def calibrated_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return a store: ``arm`` calibrated once; ``quiet`` with no run (no monitor estimate)."""
    path = tmp_path_factory.mktemp("calibrated") / "store.db"
    common = ["--who", "tester", "--database-url", f"sqlite:///{path}"]
    add = ["robot", "add", "arm", "--setup", str(CELL), "--driver", "sim"]
    assert run([*add, "--true-offsets", TRUTH_ARG, *common]) == 0
    assert run(["robot", "calibrate", "arm", "--reason", "first", *common]) == 0
    assert run(["robot", "add", "quiet", "--setup", str(CELL), "--driver", "sim", *common]) == 0
    return path


@pytest.fixture
def calibrated(
    calibrated_template: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> Cli:
    """Return the CLI on this test's own copy of the calibrated store."""
    path = tmp_path / "store.db"
    shutil.copyfile(calibrated_template, path)
    return Cli(f"sqlite:///{path}", capsys)


def check_version_contract(version: dict[str, Any]) -> None:
    """Check one object of ``robot versions --json``: the keys and their types."""
    assert VERSION_KEYS <= set(version), f"missing {VERSION_KEYS - set(version)}"
    assert type(version["version"]) is int and version["version"] >= 0
    assert version["state"] in STATES
    assert type(version["active"]) is bool
    assert version["active"] == (version["state"] == "active")
    assert len(version["offsets"]) == 6
    assert all(type(v) is float for v in version["offsets"])
    std = version["std"]
    assert std is None or (len(std) == 6 and all(s is None or type(s) is float for s in std))
    assert isinstance(version["hash"], str) and len(version["hash"]) == 64
    int(version["hash"], 16)
    assert datetime.fromisoformat(version["created_at"]).utcoffset() == timedelta(0)
    assert version["run"] is None or type(version["run"]) is int
    assert version["level"] in {"offsets", "lengths", "geometric", "elastic"}
    assert len(version["frame_errors"]) == 7 and all(len(r) == 6 for r in version["frame_errors"])
    assert len(version["compliance"]) == 6


def versions_of(cli: Cli) -> dict[str, Any]:
    """Return ``robot versions arm --json`` (a list), every version checked against the contract.

    As ``{"versions": the list, "events": every version's events, oldest first}``.
    """
    listed = cli("versions", "arm", "--json").json()
    assert isinstance(listed, list)
    for version in listed:
        check_version_contract(version)
    assert [v["version"] for v in listed] == list(range(len(listed)))
    assert sum(v["active"] for v in listed) == 1
    events = sorted((e for v in listed for e in v["events"]), key=lambda e: e["at"])
    return {"versions": listed, "events": events}


def active_of(cli: Cli) -> dict[str, Any]:
    """Return the active version of ``arm`` from ``robot versions --json``."""
    return next(v for v in versions_of(cli)["versions"] if v["active"])


# The full session ------------------------------------------------------------------------


def _add_list_show(cli: Cli) -> None:
    added = cli("add", "arm", "--setup", str(CELL), "--driver", "sim", "--true-offsets", TRUTH_ARG)
    assert added.code == 0, added.err
    assert added.out.startswith("robot arm added (sim); version 0 active")
    listed = cli("list", "--json").json()
    assert [(r["name"], r["driver"], r["active"]["version"]) for r in listed["robots"]] == [
        ("arm", "sim", 0)
    ]
    assert "arm" in cli("list").out
    shown = cli("show", "arm", "--json").json()
    assert (shown["name"], shown["driver"], shown["address"]) == ("arm", "sim", None)
    assert (shown["last_run"], shown["lock"]) == (None, None)
    assert shown["active"]["offsets"] == [0.0] * 6
    assert shown["config"]["check"]["contacts"] == 5  # the documented default
    # The arm drifts from the given offsets by far less than a microradian in a few seconds.
    np.testing.assert_allclose(shown["emulated_arm"]["true_offsets"], TRUTH, atol=1e-6)
    text = cli("show", "arm")
    assert text.code == 0 and "active version 0" in text.out and "lock: free" in text.out


def _check_and_calibrate(cli: Cli) -> dict[str, Any]:
    check = cli("check", "arm", "--who", "tester", "--json").json()
    assert (check["robot"], check["run"], check["version"], check["contacts"]) == ("arm", 1, 0, 5)
    # Version 0 is the nominal model: mrad offsets put the probe a millimetre off the plates.
    assert check["residual_rms_m"] > 1e-4
    calibration = cli("calibrate", "arm", "--who", "tester", "--reason", "first", "--json")
    doc = calibration.json()
    assert calibration.err == ""
    assert (doc["run"], doc["version"], doc["activated"]) == (2, 1, True)
    assert (doc["version_state"], doc["gates"]["outcome"]) == ("active", "activate")
    active = active_of(cli)
    assert (active["version"], active["run"], active["hash"]) == (1, 2, doc["hash"])
    np.testing.assert_allclose(active["offsets"], TRUTH, atol=RECOVERY_TOL_RAD)
    assert all(s is not None and 0 < s < RECOVERY_TOL_RAD for s in active["std"])
    return active


def _runs_as_csv(cli: Cli) -> None:
    shown = cli("runs", "arm", "--csv")
    assert shown.code == 0, shown.err
    reader = csv.DictReader(io.StringIO(shown.out))
    assert reader.fieldnames == RUN_COLUMNS
    rows = list(reader)
    assert [(r["run"], r["kind"], r["state"], r["contacts"]) for r in rows] == [
        ("2", "calibration", "succeeded", "40"),
        ("1", "check", "succeeded", "5"),
    ]
    assert rows[0]["reason"] == "first" and rows[0]["requester"] == "tester"
    for row in rows:
        start, end = (
            datetime.fromisoformat(row["started_at"]),
            datetime.fromisoformat(row["ended_at"]),
        )
        assert start <= end and float(row["cell_time_s"]) > 0
    assert strict_json(cli("runs", "arm", "--json").out)["runs"][0]["run"] == 2


def _rpy_to_matrix(rpy: str) -> np.ndarray:
    """Return URDF's rotation Rz(yaw) Ry(pitch) Rx(roll) of ``rpy`` (written independently)."""
    roll, pitch, yaw = (float(v) for v in rpy.split())
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Return the rotation by ``angle`` [rad] about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _joints(urdf_text: str) -> dict[str, ET.Element]:
    root = ET.fromstring(urdf_text)
    assert root.tag == "robot"
    return {j.get("name", ""): j for j in root.iter("joint")}


def check_urdf_offsets(urdf_text: str, offsets: list[float]) -> None:
    """Check each joint origin of ``urdf_text`` is the nominal one turned about its axis."""
    robot = load_setup(CELL).robot
    exported, nominal = _joints(urdf_text), _joints(calibrated_urdf(robot, np.zeros(6)))
    for j, name in enumerate(robot.joint_names):
        got, base = exported[name].find("origin"), nominal[name].find("origin")
        assert got is not None and base is not None
        assert got.get("xyz") == base.get("xyz")
        axis_el = exported[name].find("axis")
        assert axis_el is not None
        axis = np.array([float(v) for v in axis_el.get("xyz", "").split()])
        turn = _rpy_to_matrix(base.get("rpy", "")).T @ _rpy_to_matrix(got.get("rpy", ""))
        np.testing.assert_allclose(turn, _about(axis, offsets[j]), atol=1e-9)


def _exports(cli: Cli, tmp_path: Path, active: dict[str, Any]) -> None:
    urdf, offsets_file = tmp_path / "arm.urdf", tmp_path / "arm.json"
    written = cli("export", "arm", "--urdf", str(urdf))
    assert written.code == 0 and written.out == f"arm: version 1 written to {urdf}\n"
    text = urdf.read_text(encoding="utf-8")
    check_urdf_offsets(text, active["offsets"])
    assert text == calibrated_urdf(load_setup(CELL).robot, np.array(active["offsets"]))
    summary = cli("export", "arm", "--json", str(offsets_file)).json()
    assert summary == {
        "robot": "arm",
        "version": 1,
        "level": "offsets",
        "hash": active["hash"],
        "written": [str(offsets_file)],
    }
    doc = json.loads(offsets_file.read_text(encoding="utf-8"), parse_constant=_refuse_constant)
    assert (doc["offsets"], doc["std"]) == (active["offsets"], active["std"])
    assert doc["identifiable"] == [True] * 6
    assert doc["convention"] == "q_model = q_read + offsets" and doc["units"] == "rad"
    nominal = tmp_path / "nominal.urdf"
    assert cli("export", "arm", "--version", "0", "--urdf", str(nominal)).code == 0
    check_urdf_offsets(nominal.read_text(encoding="utf-8"), [0.0] * 6)


def _rollback_and_activate(cli: Cli) -> None:
    back = cli("rollback", "arm", "--who", "tester", "--reason", "suspect version 1", "--json")
    assert (back.json()["version"], back.json()["active"]) == (0, True)
    doc = versions_of(cli)
    assert [v["state"] for v in doc["versions"]] == ["active", "superseded"]
    last = doc["events"][-1]
    assert (last["kind"], last["version"], last["who"]) == ("rollback", 0, "tester")
    assert last["reason"] == "suspect version 1"
    assert "rollback  by tester: suspect version 1" in cli("versions", "arm").out
    again = cli("activate", "arm", "1", "--who", "tester", "--reason", "checked")
    assert again.code == 0 and again.out.startswith("arm: version 1 active (hash ")
    doc = versions_of(cli)
    assert [v["state"] for v in doc["versions"]] == ["superseded", "active"]
    assert (doc["events"][-1]["kind"], doc["events"][-1]["version"]) == ("activate", 1)


def test_a_full_session_from_add_to_activate(
    database_url: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cli = Cli(database_url, capsys)
    _add_list_show(cli)
    active = _check_and_calibrate(cli)
    _runs_as_csv(cli)
    _exports(cli, tmp_path, active)
    _rollback_and_activate(cli)
    shown = cli("show", "arm", "--json").json()
    assert shown["active"]["version"] == 1 and shown["last_run"]["run"] == 2


def test_versions_csv_has_one_row_per_version_with_the_offsets(calibrated: Cli) -> None:
    shown = calibrated("versions", "arm", "--csv")
    assert shown.code == 0, shown.err
    rows = list(csv.DictReader(io.StringIO(shown.out)))
    active = active_of(calibrated)
    assert [(r["version"], r["state"], r["active"]) for r in rows] == [
        ("0", "superseded", "False"),
        ("1", "active", "True"),
    ]
    assert [float(rows[1][f"o{j}"]) for j in range(1, 7)] == active["offsets"]
    assert [rows[0][f"std{j}"] for j in range(1, 7)] == [""] * 6  # version 0 has no std
    assert "events:" not in shown.out  # the CSV is the table alone
    text = calibrated("versions", "arm").out.splitlines()
    mrad = " ".join(f"{v * 1e3:+.3f}" for v in active["offsets"])
    assert text[2].startswith("     1*  active") and mrad in text[2] and text[3] == "events:"


# A knock, parked by the jump gate ------------------------------------------------------


def test_a_knocked_arm_is_parked_by_the_jump_gate_and_activated_by_hand(calibrated: Cli) -> None:
    before = calibrated("show", "arm", "--json").json()["emulated_arm"]
    knocked = calibrated("knock", "arm", "--delta", "0,0,0,0,0,0.05", "--json").json()
    assert knocked["knocks"] == before["knocks"] + 1
    step = np.array(knocked["true_offsets"]) - np.array(before["true_offsets"])
    np.testing.assert_allclose(step, [0, 0, 0, 0, 0, 0.05], atol=1e-6)  # plus a little drift

    parked = calibrated("calibrate", "arm", "--who", "tester", "--reason", "after the knock")
    assert parked.code == 9, parked.err
    head, *lines = parked.out.splitlines()
    assert "version 2 parked" in head
    jump = next(line for line in lines if line.strip().startswith("gate jump"))
    assert "FAIL" in jump and "q6" in jump
    assert "version 2 parked by the jump gate" in parked.err
    assert "zerocal robot activate arm 2" in parked.err
    states = [v["state"] for v in versions_of(calibrated)["versions"]]
    assert states == ["superseded", "active", "parked"]

    activated = calibrated("activate", "arm", "2", "--who", "tester", "--reason", "checked the arm")
    assert activated.code == 0, activated.err
    doc = versions_of(calibrated)
    assert [v["state"] for v in doc["versions"]] == ["superseded", "superseded", "active"]
    last = doc["events"][-1]
    assert (last["kind"], last["version"], last["reason"]) == ("activate", 2, "checked the arm")
    assert abs(doc["versions"][2]["offsets"][5] - doc["versions"][1]["offsets"][5] - 0.05) < 1e-3


# History ------------------------------------------------------------------------------

T0 = datetime(2026, 12, 15, 10, 0, tzinfo=UTC)
# Twelve estimates ten minutes apart from 10:00 UTC; estimate k has error (k + 1) um, std k/10 um.
ESTIMATES = [(T0 + timedelta(minutes=10 * k), (k + 1) * 1e-6, k * 1e-7) for k in range(12)]


def _insert_estimates(url: str) -> None:
    engine = make_engine(url)
    try:
        with Session(engine) as session, session.begin():
            robot_id = registry.robot_row(session, "quiet").id
            rows = [(t, e, s, {"k": k}) for k, (t, e, s) in enumerate(ESTIMATES)]
            assert add_estimates(session, robot_id, rows, state_version=1) == 12
    finally:
        engine.dispose()


def test_history_is_empty_before_any_estimate(calibrated: Cli) -> None:
    assert calibrated("history", "quiet").out == "(none)\n"
    empty = {"robot": "quiet", "since": None, "until": None, "every_s": None, "rows": []}
    assert calibrated("history", "quiet", "--json").json() == empty
    assert calibrated("history", "quiet", "--csv").out == "t,tcp_error_m,tcp_error_std_m\n"
    hourly = calibrated("history", "quiet", "--every", "1h", "--json").json()
    assert (hourly["every_s"], hourly["rows"]) == (3600.0, [])


@pytest.mark.parametrize(
    "since",
    ["2026-12-15T10:30:00Z", "2026-12-15T10:30:00+00:00", "2026-12-15T11:30:00+01:00"],
)
def test_history_lists_the_estimates_in_the_range(calibrated: Cli, since: str) -> None:
    _insert_estimates(calibrated.url)
    window = ("history", "quiet", "--since", since, "--until", "2026-12-15T11:00:00Z")
    doc = calibrated(*window, "--json").json()
    assert datetime.fromisoformat(doc["since"]) == T0 + timedelta(minutes=30)
    wanted = ESTIMATES[3:6]  # 10:30, 10:40, 10:50; 11:00 is the open end
    assert [
        (datetime.fromisoformat(r["t"]), r["tcp_error_m"], r["tcp_error_std_m"])
        for r in doc["rows"]
    ] == wanted
    rows = list(csv.DictReader(io.StringIO(calibrated(*window, "--csv").out)))
    assert [(datetime.fromisoformat(r["t"]), float(r["tcp_error_m"])) for r in rows] == [
        (t, e) for t, e, _ in wanted
    ]
    text = calibrated(*window).out.splitlines()
    assert text[0].split() == ["t", "tcp_error_m", "tcp_error_std_m"] and len(text) == 4
    assert text[1].split()[0] == "2026-12-15T10:30:00+00:00"
    everything = calibrated("history", "quiet", "--json").json()["rows"]
    assert len(everything) == 12


def test_history_every_gives_one_row_per_interval(calibrated: Cli) -> None:
    _insert_estimates(calibrated.url)
    doc = calibrated("history", "quiet", "--every", "1h", "--json").json()
    assert doc["every_s"] == 3600.0
    first, second = doc["rows"]
    assert (first["start"], first["end"], first["n"]) == (
        "2026-12-15T10:00:00+00:00",
        "2026-12-15T11:00:00+00:00",
        6,
    )
    assert first["tcp_error_mean_m"] == pytest.approx(3.5e-6, rel=1e-12)
    assert (first["tcp_error_max_m"], first["tcp_error_std_m"]) == (6e-6, 5e-7)
    assert datetime.fromisoformat(first["last_t"]) == ESTIMATES[5][0]
    assert (second["n"], second["tcp_error_max_m"]) == (6, 12e-6)
    since = ("--since", "2026-12-15T10:20:00Z", "--until", "2026-12-15T11:20:00Z")
    part = calibrated("history", "quiet", "--every", "30min", *since, "--csv")
    rows = list(csv.DictReader(io.StringIO(part.out)))
    # Buckets are aligned to the epoch: 10:00 holds 10:20 only, 10:30 three, 11:00 two.
    assert [(r["start"][11:16], r["n"]) for r in rows] == [
        ("10:00", "1"),
        ("10:30", "3"),
        ("11:00", "2"),
    ]
    assert list(rows[0]) == BUCKET_COLUMNS
    text = calibrated("history", "quiet", "--every", "1d").out.splitlines()
    assert len(text) == 2 and text[1].split()[:3] == [
        "2026-12-15T00:00:00+00:00",
        "2026-12-16T00:00:00+00:00",
        "12",
    ]


# Strict JSON, the script -----------------------------------------------------------------

READS: list[tuple[str, ...]] = [
    ("list",),
    ("show", "arm"),
    ("versions", "arm"),
    ("runs", "arm"),
    ("history", "quiet"),
    ("history", "quiet", "--every", "1h"),
    ("history", "arm"),
    ("check", "arm", "-n", "2"),
    ("force", "arm", "--reason", "json"),
    ("knock", "arm", "--delta", "0,0,0,0,0,0.001"),
]


def test_json_outputs_are_strict_json(calibrated: Cli) -> None:
    _insert_estimates(calibrated.url)
    for argv in READS:
        doc = calibrated(*argv, "--json").json()  # one line, no NaN or Infinity
        # one object; versions: a list of objects (the contract)
        assert isinstance(doc, list if argv[0] == "versions" else dict), argv
    shown = calibrated("show", "arm", "--json").json()
    assert shown["last_run"]["kind"] == "calibration" and shown["last_run"]["state"] == "planned"
    version_0 = versions_of(calibrated)["versions"][0]
    assert version_0["std"] is None  # no std known: null, never NaN


def script(*argv: str, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(EXE), "robot", *argv],
        capture_output=True,
        text=True,
        timeout=GUARD_S,
        check=False,
        env=env,
    )


def test_the_script_takes_the_store_from_the_environment(tmp_path: Path) -> None:
    env = {**os.environ, "ZEROCAL_DATABASE_URL": f"sqlite:///{tmp_path / 'env.db'}"}
    added = script(
        "add", "cell7", "--setup", str(CELL), "--driver", "ur", "--host", "10.9.8.7", env=env
    )
    assert (added.returncode, added.stderr) == (0, "")
    listed = script("list", "--json", env=env)
    assert listed.returncode == 0 and listed.stderr == ""
    robots = strict_json(listed.stdout)["robots"]
    assert [(r["name"], r["driver"], r["address"]) for r in robots] == [("cell7", "ur", "10.9.8.7")]
    versions = script("versions", "cell7", "--csv", env=env)
    assert versions.returncode == 0
    assert [r["version"] for r in csv.DictReader(io.StringIO(versions.stdout))] == ["0"]
