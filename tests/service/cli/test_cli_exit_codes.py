"""Every documented exit code through the real command line (``service.cli.main.run`` in-process).

Faults that the command line cannot ask for (a protective stop, a missing
plate, a bug) are injected into the real emulator or the real command
function; everything else is a real file or a real option.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from calibration.design.ik import solve_ik
from calibration.errors import (
    ContactNotDetected,
    IKFailed,
    InputError,
    InsufficientSamples,
    PoorObservability,
    ProtectiveStop,
    RobotConnectionLost,
    ZerocalError,
)
from calibration.io.setup import load_setup
from calibration.models.kinematics import tcp_pose_jacobian
from service.cli import console as cli_console
from service.cli import main as cli
from service.cli.main import EXIT_MEANINGS, Exit, exit_code, run
from service.commands import cell, files
from service.drivers.errors import DriverUnavailable, ImplausibleKinematics
from service.store.errors import StoreError
from sim.emulator import Emulator
from sim.errors import SimulationUnstable
from sim.faults import PlateMissingFault, ProtectiveStopFault
from tests.support.paths import ROOT

ROOT = ROOT
CELL = ROOT / "examples" / "cell.toml"
TRUTH = "0.01,-0.02,0.015,0.007,-0.011,0.019"


def synth(tmp_path: Path, capsys, n: int = 40, setup: Path = CELL) -> Path:
    out = tmp_path / "contacts.csv"
    assert run(["synth", str(setup), "-n", str(n), "--true-offsets", TRUTH, "-o", str(out)]) == 0
    capsys.readouterr()
    return out


def setup_with(tmp_path: Path, old: str, new: str, name: str = "cell.toml") -> Path:
    text = CELL.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


def one_error_line(err: str, command: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith(f"zerocal {command}: ")]
    assert len(lines) == 1, err
    return lines[0]


def with_fault(monkeypatch, fault) -> None:
    """Make the CLI's emulated cell inject ``fault`` (the CLI cannot ask for one)."""

    class Faulty(Emulator):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self.inject(fault)

    monkeypatch.setattr(cell, "Emulator", Faulty)


def test_the_table_gives_each_category_its_code_and_subclasses_inherit_it():
    assert exit_code(InputError("x", "bad")) == 2
    assert exit_code(InsufficientSamples(3, 6)) == 3
    assert exit_code(PoorObservability(1e-9, 1e-6)) == 4
    assert exit_code(IKFailed("unreachable")) == 5
    assert exit_code(ContactNotDetected(0, 0.1, 0.006)) == 6
    assert exit_code(ProtectiveStop("test")) == 7
    assert exit_code(RobotConnectionLost("test")) == 7
    assert exit_code(SimulationUnstable(0.1, "nan")) == 7  # a RobotError wherever it lives
    assert exit_code(ImplausibleKinematics("h:1", "ur5", 1.0, 0.02)) == 7
    assert exit_code(DriverUnavailable("ur-rtde", "ur")) == 8
    assert exit_code(StoreError("sqlite:///x.db", "unavailable: test")) == 10
    assert exit_code(ZerocalError("uncategorised")) == 1


def test_calibration_errors_know_nothing_of_exit_codes():
    import calibration.errors as errors

    for value in vars(errors).values():
        if isinstance(value, type) and issubclass(value, BaseException):
            assert not hasattr(value, "exit_code"), value


def test_help_epilog_and_module_docstring_list_every_code(capsys):
    with pytest.raises(SystemExit) as info:
        run(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    doc = cli.__doc__ or ""
    for code, meaning in EXIT_MEANINGS.items():
        assert re.search(rf"^\s+{int(code)}\s+{re.escape(meaning)}$", out, re.M), (code, out)
        assert re.search(rf"^\s*{int(code)}\s+\S", doc, re.M), code
    assert set(EXIT_MEANINGS) == set(Exit)


def test_a_bug_is_an_internal_error_in_one_line(tmp_path, capsys, monkeypatch):
    samples = synth(tmp_path, capsys)

    def broken(*args, **kwargs):
        raise ValueError("shapes (3,) and (4,) not aligned")

    monkeypatch.setattr(files, "solve_model", broken)
    monkeypatch.delenv("ZEROCAL_DEBUG", raising=False)
    assert run(["solve", str(CELL), str(samples)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == (
        "zerocal solve: internal error: ValueError: shapes (3,) and (4,) not aligned; "
        "rerun with --debug for the traceback\n"
    )


@pytest.mark.parametrize("how", ["flag", "env"])
def test_debug_shows_the_traceback(tmp_path, capsys, monkeypatch, how):
    samples = synth(tmp_path, capsys)

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("SVD did not converge")

    monkeypatch.setattr(files, "solve_model", broken)
    argv = ["solve", str(CELL), str(samples)]
    if how == "flag":
        argv = ["--debug", *argv]
    else:
        monkeypatch.setenv("ZEROCAL_DEBUG", "1")
    assert run(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):")
    assert "in broken" in err
    assert (
        err.splitlines()[-1] == "zerocal solve: internal error: LinAlgError: SVD did not converge"
    )


def test_too_few_contacts_from_an_emulated_run_exits_3(capsys):
    assert run(["calibrate", str(CELL), "--random", "-n", "5"]) == 3
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "5 usable contacts" in one_error_line(captured.err, "calibrate")


def test_copies_of_a_few_contacts_on_an_estimated_plate_exit_3(tmp_path, capsys):
    # Two contacts, one written thirty times: rows are not poses.
    setup = setup_with(tmp_path, "size = [0.30, 0.30]", "size = [0.30, 0.30]\nestimate = true")
    rows = synth(tmp_path, capsys, n=3).read_text().splitlines()
    samples = tmp_path / "repeated.csv"
    samples.write_text("\n".join([rows[0], *rows[1:2] * 30, rows[2]]) + "\n")
    assert run(["solve", str(setup), str(samples), "--export-json", str(tmp_path / "o.json")]) == 3
    assert "distinct poses" in one_error_line(capsys.readouterr().err, "solve")
    assert not (tmp_path / "o.json").exists()


def test_an_estimated_plate_touched_along_one_line_exits_4(tmp_path, capsys):
    # Twelve distinct poses whose probe centres lie on one line of the plate: the
    # plate's tilt about that line is not determined by any number of them.
    setup_path = setup_with(tmp_path, "size = [0.30, 0.30]", "size = [0.30, 0.30]\nestimate = true")
    setup = load_setup(setup_path)
    first = synth(tmp_path, capsys, n=1).read_text().splitlines()[1].split(",")
    q0 = np.array([float(v) for v in first[1:7]])
    tcp0, rot0, _ = tcp_pose_jacobian(setup.robot, q0[None], setup.probe.tcp_in_flange)
    u, _ = setup.plates[0].axes()
    steps = np.linspace(-0.04, 0.04, 12)
    q, ok = solve_ik(
        setup, tcp0 + steps[:, None] * u, np.repeat(rot0, 12, 0), np.repeat(q0[None], 12, 0)
    )
    assert ok.all()
    samples = tmp_path / "line.csv"
    samples.write_text(
        "plane,q1,q2,q3,q4,q5,q6\n"
        + "".join("plate0," + ",".join(repr(float(v)) for v in row) + "\n" for row in q)
    )
    assert (
        run(["solve", str(setup_path), str(samples), "--export-json", str(tmp_path / "o.json")])
        == 4
    )
    assert "the pose of plate0 is not determined" in one_error_line(
        capsys.readouterr().err, "solve"
    )
    assert not (tmp_path / "o.json").exists()


def test_an_unreachable_plate_exits_5_and_writes_nothing(tmp_path, capsys):
    setup = setup_with(tmp_path, "point = [0.0, -0.45, 0.10]", "point = [0.0, -4.5, 0.10]")
    out = tmp_path / "contacts.csv"
    assert run(["probe", str(setup), "--random", "-n", "4", "-o", str(out)]) == 5
    assert "reachable" in one_error_line(capsys.readouterr().err, "probe")
    assert not out.exists()


def test_every_pose_failing_exits_with_the_failures_code_6(tmp_path, capsys, monkeypatch):
    with_fault(monkeypatch, PlateMissingFault(plate=0))
    out = tmp_path / "contacts.csv"
    assert run(["probe", str(CELL), "--random", "-n", "3", "-o", str(out)]) == 6
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "no contact within" in one_error_line(captured.err, "probe")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_protective_stop_exits_7_after_ending_the_progress_line(tmp_path, capsys, monkeypatch):
    with_fault(monkeypatch, ProtectiveStopFault(approach=4))
    monkeypatch.setattr(cli_console, "_stderr_is_terminal", lambda: True)
    out = tmp_path / "contacts.csv"
    assert run(["probe", str(CELL), "--random", "-n", "6", "-o", str(out)]) == 7
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "\rprobe" in captured.err  # the progress bar was drawn ...
    before, line, after = captured.err.rpartition("zerocal probe: error: protective stop")
    assert before.endswith("\n") and line  # ... and ended before the message
    assert after.endswith("\n") and "\r" not in after
    assert not out.exists()


def test_a_protective_stop_in_calibrate_exits_7(capsys, monkeypatch):
    with_fault(monkeypatch, ProtectiveStopFault(approach=0))
    assert run(["calibrate", str(CELL), "--random", "-n", "8", "--json"]) == 7
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "protective stop" in one_error_line(captured.err, "calibrate")


def test_an_untrustworthy_result_exits_9_and_exports_nothing(tmp_path, capsys):
    # Contacts from the example plate, solved against a plate 0.5 m higher:
    # no offsets explain them and the fit does not converge.
    samples = synth(tmp_path, capsys)
    moved = setup_with(tmp_path, "point = [0.0, -0.45, 0.10]", "point = [0.0, -0.45, 0.60]")
    urdf, offsets = tmp_path / "out.urdf", tmp_path / "out.json"
    exports = ["--export-urdf", str(urdf), "--export-json", str(offsets)]
    assert run(["solve", str(moved), str(samples), "--loss", "linear", "--json", *exports]) == 9
    captured = capsys.readouterr()
    assert captured.out.count("\n") == 1 and '"converged": false' in captured.out
    line = one_error_line(captured.err, "solve")
    assert line.startswith("zerocal solve: result not trustworthy: the fit did not converge")
    assert line.endswith("nothing exported")
    assert not urdf.exists() and not offsets.exists()

    assert run(["solve", str(moved), str(samples), "--loss", "linear", *exports]) == 9
    assert "verdict: NOT trustworthy" in capsys.readouterr().out

    anyway = [*exports, "--export-anyway"]
    assert run(["solve", str(moved), str(samples), "--loss", "linear", *anyway]) == 9
    assert "exported anyway" in capsys.readouterr().err
    assert urdf.is_file() and offsets.is_file()


def test_a_trustworthy_result_says_so(tmp_path, capsys):
    samples = synth(tmp_path, capsys)
    assert run(["solve", str(CELL), str(samples)]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "verdict: ok"
