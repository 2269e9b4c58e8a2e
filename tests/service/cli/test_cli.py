"""The ``zerocal`` command line: synth, solve, JSON and table output, exit codes, exports."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from calibration.io.samples import load_samples
from calibration.io.setup import load_setup
from calibration.models.kinematics import chain_state
from service.cli.main import run
from tests.support.cells import HORIZONTAL_AXIAL as HORIZONTAL
from tests.support.paths import ROOT

EXAMPLES = ROOT / "examples"
CELL = EXAMPLES / "cell.toml"
TRUTH = np.array([0.012, -0.021, 0.015, 0.007, -0.011, 0.019])
TRUTH_ARG = ",".join(repr(float(v)) for v in TRUTH)

SOLVE_KEYS = {
    "offsets",
    "std",
    "identifiable",
    "min_singular_value",
    "condition_number",
    "residual_rms_m",
    "iterations",
    "inliers",
    "outliers",
    "planes",
    "level",
    "tcp_error_predicted_mm",
    "model",
}
EXTRA_KEYS = {"reasons", "converged", "distinct_poses", "verdict"}


def strict_json(text: str) -> dict:
    """Parse ``text`` as one JSON object, refusing NaN and Infinity (not JSON)."""

    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not JSON")

    doc = json.loads(text, parse_constant=refuse)
    assert isinstance(doc, dict)
    return doc


def synth(capsys, setup: Path, out: Path, n: int = 40, seed: int = 3) -> None:
    code = run(
        [
            "synth",
            str(setup),
            "--count",
            str(n),
            "--true-offsets",
            TRUTH_ARG,
            "--seed",
            str(seed),
            "-o",
            str(out),
        ]
    )
    assert code == 0
    assert capsys.readouterr().out == f"wrote {n} contacts to {out}\n"


def solve_json(capsys, setup: Path, samples: Path, *extra: str, code: int = 0) -> dict:
    """Return the JSON of ``zerocal solve --json``, which must exit with ``code``.

    At 0 stderr is empty; at 9 (not trustworthy) it is the one line saying why.
    """
    exited = run(["solve", str(setup), str(samples), "--json", *extra])
    captured = capsys.readouterr()
    assert exited == code, captured.err
    if code == 0:
        assert captured.err == ""
    else:
        assert captured.err.startswith("zerocal solve: result not trustworthy: ")
        assert captured.err.count("\n") == 1
    assert captured.out.endswith("\n")
    assert captured.out.count("\n") == 1  # exactly one line: one object
    return strict_json(captured.out)


def is_float(value: object) -> bool:
    return isinstance(value, float) and np.isfinite(value)


def test_synth_then_solve_json_recovers_truth(tmp_path: Path, capsys) -> None:
    samples = tmp_path / "X.csv"
    synth(capsys, CELL, samples)
    assert len(load_samples(samples, load_setup(CELL))) == 40
    doc = solve_json(capsys, CELL, samples)
    assert set(doc) == SOLVE_KEYS | EXTRA_KEYS
    assert len(doc["offsets"]) == 6 and all(is_float(v) for v in doc["offsets"])
    np.testing.assert_allclose(doc["offsets"], TRUTH, rtol=0, atol=1e-9)
    assert len(doc["std"]) == 6 and all(is_float(v) and v >= 0 for v in doc["std"])
    assert doc["identifiable"] == [True] * 6
    assert is_float(doc["min_singular_value"]) and doc["min_singular_value"] > 0
    assert is_float(doc["condition_number"]) and doc["condition_number"] >= 1
    assert is_float(doc["residual_rms_m"]) and doc["residual_rms_m"] < 1e-9
    assert isinstance(doc["iterations"], int) and doc["iterations"] >= 1
    assert doc["inliers"] == 40
    assert doc["outliers"] == []
    assert set(doc["planes"]) == {"plate0"}
    assert doc["planes"]["plate0"]["contacts"] == 40
    assert doc["reasons"] == []
    assert doc["converged"] is True
    assert doc["level"] == "offsets" == doc["model"]["level"]  # exact offsets: no more
    predicted = doc["tcp_error_predicted_mm"]
    assert is_float(predicted) and 0 < predicted < 0.5  # under the default bound of 0.5 mm
    assert predicted == doc["model"]["tcp_error_predicted_mm"]
    assert doc["verdict"] == {"ok": True, "reasons": []}


def test_same_seed_gives_same_file_other_seed_another(tmp_path: Path, capsys) -> None:
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    synth(capsys, CELL, a, n=10, seed=3)
    synth(capsys, CELL, b, n=10, seed=3)
    synth(capsys, CELL, c, n=10, seed=4)
    assert a.read_text() == b.read_text()
    assert a.read_text() != c.read_text()


def test_console_script(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / "zerocal"
    assert exe.is_file()
    samples = tmp_path / "X.csv"
    synth_run = subprocess.run(
        [
            str(exe),
            "synth",
            str(CELL),
            "--count",
            "40",
            "--true-offsets",
            TRUTH_ARG,
            "--seed",
            "3",
            "-o",
            str(samples),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert synth_run.returncode == 0, synth_run.stderr
    solve_run = subprocess.run(
        [str(exe), "solve", str(CELL), str(samples), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert solve_run.returncode == 0, solve_run.stderr
    doc = strict_json(solve_run.stdout)
    assert set(doc) == SOLVE_KEYS | EXTRA_KEYS
    np.testing.assert_allclose(doc["offsets"], TRUTH, rtol=0, atol=1e-9)
    failing = subprocess.run(
        [str(exe), "solve", str(CELL), str(tmp_path / "missing.csv")],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert failing.returncode == 2
    assert failing.stdout == ""
    assert str(tmp_path / "missing.csv") in failing.stderr
    assert "Traceback" not in failing.stderr


def test_table_lists_every_joint(tmp_path: Path, capsys) -> None:
    samples = tmp_path / "X.csv"
    synth(capsys, CELL, samples)
    assert run(["solve", str(CELL), str(samples)]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:2] == ["joint", "offset"]
    for j in range(6):
        row = [line for line in lines if re.match(rf"^\s*{j + 1}\s", line)]
        assert len(row) == 1, out
        fields = row[0].split()
        assert float(fields[1]) == pytest.approx(TRUTH[j], abs=1e-6)
        assert float(fields[2]) == pytest.approx(np.degrees(TRUTH[j]), abs=1e-4)
        assert fields[-1] == "yes"
    assert "contacts: 40, inliers: 40, outliers: none" in out
    assert "plane plate0 (known): 40 contacts" in out
    assert "note:" not in out


def test_horizontal_plate_and_axial_probe_report_unidentifiable(tmp_path: Path, capsys) -> None:
    setup = tmp_path / "horizontal.toml"
    setup.write_text(HORIZONTAL)
    samples = tmp_path / "X.csv"
    synth(capsys, setup, samples, n=30, seed=1)
    # The base joint's prior (0.05 rad) turns the TCP by some 23 mm over the
    # working volume: the verdict says so (exit 9) and the report is still whole.
    doc = solve_json(capsys, setup, samples, code=9)
    expected = [False, True, True, True, True, False]
    assert doc["identifiable"] == expected
    for j, ok in enumerate(expected):
        if ok:
            assert is_float(doc["std"][j])
            assert doc["offsets"][j] == pytest.approx(TRUTH[j], abs=1e-9)
        else:
            assert doc["std"][j] is None
            assert doc["offsets"][j] == 0.0  # held at the default prior
    assert len(doc["reasons"]) == 2
    assert doc["reasons"][0].startswith("joint 1: ")
    assert doc["reasons"][1].startswith("joint 6: ")
    assert doc["verdict"]["ok"] is False
    assert doc["model"]["held_by_prior"] == ["joint 1 offset", "joint 6 offset"]
    assert doc["tcp_error_predicted_mm"] > 0.5
    (why,) = doc["verdict"]["reasons"]
    assert "predicted TCP error over the working volume" in why
    assert "do not cover the workspace" in why
    assert "holds joint 1 offset, joint 6 offset" in why

    assert run(["solve", str(setup), str(samples)]) == 9
    out = capsys.readouterr().out
    notes = [line for line in out.splitlines() if line.startswith("note: ")]
    assert len(notes) == 2
    assert notes[0].startswith("note: joint 1: ")
    assert notes[1].startswith("note: joint 6: ")
    for j in (1, 6):
        (row,) = [line for line in out.splitlines() if re.match(rf"^\s*{j}\s", line)]
        assert "no (held at prior)" in row
    assert "verdict: NOT trustworthy" in out


def test_unidentifiable_offsets_held_at_given_prior(tmp_path: Path, capsys) -> None:
    setup = tmp_path / "horizontal.toml"
    setup.write_text(HORIZONTAL)
    samples = tmp_path / "X.csv"
    synth(capsys, setup, samples, n=30, seed=1)
    prior = [0.003, 0.0, 0.0, 0.0, 0.0, -0.004]
    doc = solve_json(capsys, setup, samples, "--prior-offsets", ",".join(map(str, prior)), code=9)
    assert doc["offsets"][0] == 0.003
    assert doc["offsets"][5] == -0.004
    np.testing.assert_allclose(doc["offsets"][1:5], TRUTH[1:5], rtol=0, atol=1e-9)


def test_bad_samples_file_exits_2_naming_file_and_line(tmp_path: Path, capsys) -> None:
    samples = tmp_path / "bad.csv"
    samples.write_text(
        "plane,q1,q2,q3,q4,q5,q6\n"
        "plate0,0.1,-1.2,1.0,-1.4,1.5,0.2\n"
        "plate0,0.1,-1.2,oops,-1.4,1.5,0.2\n"
    )
    urdf, offsets = tmp_path / "out.urdf", tmp_path / "out.json"
    code = run(
        [
            "solve",
            str(CELL),
            str(samples),
            "--json",
            "--export-urdf",
            str(urdf),
            "--export-json",
            str(offsets),
        ]
    )
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    assert f"{samples}:3: q3='oops' is not a number" in captured.err
    assert not urdf.exists() and not offsets.exists()


def test_bad_setup_file_exits_2_naming_file_and_line(tmp_path: Path, capsys) -> None:
    setup = tmp_path / "cell.toml"
    setup.write_text(CELL.read_text().replace("radius = 0.01", "radius = -0.01"))
    line = 1 + setup.read_text().splitlines().index(
        next(x for x in setup.read_text().splitlines() if x.startswith("radius = -0.01"))
    )
    assert run(["solve", str(setup), str(EXAMPLES / "samples.csv")]) == 2
    assert f"{setup}:{line}: probe.radius" in capsys.readouterr().err


def test_too_few_contacts_exits_3_and_writes_nothing(tmp_path: Path, capsys) -> None:
    samples = tmp_path / "few.csv"
    synth(capsys, CELL, samples, n=5)
    urdf, offsets = tmp_path / "out.urdf", tmp_path / "out.json"
    code = run(
        [
            "solve",
            str(CELL),
            str(samples),
            "--export-urdf",
            str(urdf),
            "--export-json",
            str(offsets),
        ]
    )
    captured = capsys.readouterr()
    assert code == 3
    assert captured.out == ""
    assert "5 usable contacts" in captured.err
    assert not urdf.exists() and not offsets.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["few.csv"]


@pytest.mark.parametrize(
    "value", ["1,2,3", "0,0,0,0,0,0,0", "a,b,c,d,e,f", "0,0,0,0,0,nan", "0,0,inf,0,0,0"]
)
def test_bad_offsets_argument_is_an_argparse_error(tmp_path: Path, capsys, value: str) -> None:
    out = tmp_path / "X.csv"
    with pytest.raises(SystemExit) as info:
        run(["synth", str(CELL), "--true-offsets", value, "-o", str(out)])
    assert info.value.code == 2
    assert "--true-offsets" in capsys.readouterr().err
    assert not out.exists()


def test_bad_prior_offsets_argument_is_an_argparse_error(tmp_path: Path, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        run(["solve", str(CELL), str(EXAMPLES / "samples.csv"), "--prior-offsets", "0,0"])
    assert info.value.code == 2
    assert "--prior-offsets" in capsys.readouterr().err


def test_non_positive_n_exits_2(tmp_path: Path, capsys) -> None:
    out = tmp_path / "X.csv"
    with pytest.raises(SystemExit) as info:
        run(["synth", str(CELL), "--count", "0", "-o", str(out)])
    assert info.value.code == 2
    assert "-n/--count" in capsys.readouterr().err
    assert not out.exists()


def test_exports_written_after_a_successful_solve(tmp_path: Path, capsys) -> None:
    samples = tmp_path / "X.csv"
    synth(capsys, CELL, samples)
    urdf, offsets = tmp_path / "calibrated.urdf", tmp_path / "offsets.json"
    doc = solve_json(
        capsys, CELL, samples, "--export-urdf", str(urdf), "--export-json", str(offsets)
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "X.csv",
        "calibrated.urdf",
        "offsets.json",
    ]
    exported = strict_json(offsets.read_text())
    assert exported["convention"] == "q_model = q_read + offsets"
    assert exported["offsets"] == doc["offsets"]
    assert exported["identifiable"] == doc["identifiable"]
    # The calibrated URDF at the readings gives the nominal pose at q_read + offsets.
    robot = load_setup(CELL).robot
    q_read = load_samples(samples, load_setup(CELL)).q_read
    model = pin.buildModelFromXML(urdf.read_text())
    data = model.createData()
    frame = model.getFrameId("tool0")
    nominal = chain_state(robot, q_read + TRUTH).flange2base
    for q, expected in zip(q_read, nominal, strict=True):
        pin.framesForwardKinematics(model, data, q)
        np.testing.assert_allclose(data.oMf[frame].homogeneous, expected, atol=1e-9)


def test_export_to_a_missing_directory_is_reported(tmp_path: Path, capsys) -> None:
    samples = tmp_path / "X.csv"
    synth(capsys, CELL, samples, n=10)
    target = tmp_path / "no" / "such" / "offsets.json"
    code = run(["solve", str(CELL), str(samples), "--export-json", str(target)])
    assert code == 2
    assert str(target) in capsys.readouterr().err
