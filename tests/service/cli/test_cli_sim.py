"""``zerocal probe``, ``calibrate`` and ``study`` on the real MuJoCo emulated cell."""

from __future__ import annotations

import csv
import json

import numpy as np

from calibration.identify.study import PAPER_TABLE1
from calibration.io.samples import load_samples
from calibration.io.setup import load_setup
from service.cli.main import run
from tests.support.hostile import zerocal
from tests.support.paths import ROOT

ROOT = ROOT
CELL = ROOT / "examples" / "cell.toml"
TRUE = [0.004, -0.003, 0.005, -0.002, 0.003, -0.004]


def test_probe_writes_contacts_with_wrenches(tmp_path, capsys):
    out = tmp_path / "contacts.csv"
    assert run(["probe", str(CELL), "--count", "12", "--random", "-o", str(out)]) == 0
    assert "wrote 12 contacts" in capsys.readouterr().out
    samples = load_samples(out, load_setup(CELL))
    assert len(samples) == 12 and samples.wrench is not None
    assert samples.times is not None and all(t.tzinfo is not None for t in samples.times)
    assert list(samples.times) == sorted(samples.times)  # robot clock order
    # Each contact pressed the plate with about the 5 N threshold, along the normal.
    assert np.all(np.linalg.norm(samples.wrench[:, :3], axis=1) > 4.0)


def test_calibrate_json_recovers_the_hidden_offsets(capsys):
    assert run(["calibrate", str(CELL), "--count", "24", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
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
        "true_offsets",
        "tcp_error_before_mm",
        "tcp_error_after_mm",
        "contacts",
        "cell_time_s",
    ):
        assert key in out, key
    assert out["true_offsets"] == TRUE and out["contacts"] == 24
    assert out["identifiable"] == [True] * 6
    np.testing.assert_allclose(out["offsets"], TRUE, atol=5e-4)
    assert out["tcp_error_before_mm"] > 1.0 and out["tcp_error_after_mm"] < 0.2
    assert out["cell_time_s"] > 24  # seconds of emulated robot time, not zero


def test_calibrate_uses_a_poses_file_from_plan(tmp_path, capsys):
    poses = tmp_path / "poses.csv"
    assert run(["plan", str(CELL), "--count", "15", "--pool", "400", "-o", str(poses)]) == 0
    capsys.readouterr()
    code = run(
        [
            "calibrate",
            str(CELL),
            "--poses",
            str(poses),
            "--json",
            "--true-offsets",
            "0.002,0.001,-0.002,0.003,-0.001,0.002",
        ]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["contacts"] == 15
    np.testing.assert_allclose(
        out["offsets"], [0.002, 0.001, -0.002, 0.003, -0.001, 0.002], atol=5e-4
    )


def test_study_quick_prints_the_table_its_own_runs_give(tmp_path):
    # Through the entry point (in-process): the runs CSV is zerocal's own
    # measurement, and the printed Table 1 must be what those runs give, not a
    # constant.
    run = zerocal("study", "--quick", "--output-dir", "out", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    with (tmp_path / "out" / "study_runs.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    # --quick: one noise pair (the paper's q 0.0005 rad, p 0.001 m), sizes 20, 40, 70, 80, 3 runs.
    assert len(rows) == 4 * 3 and {r["identifiable"] for r in rows} == {"6"}
    assert {r["error"] for r in rows} == {""}
    assert {(float(r["q_noise"]), float(r["p_noise"])) for r in rows} == {(0.0005, 0.001)}
    error = np.array([float(r["rms_error_rad"]) for r in rows])
    predicted = np.array([float(r["predicted_rms_rad"]) for r in rows])
    assert np.all(np.isfinite(error) & (error > 0)) and np.all(np.isfinite(predicted))
    # Each run's error against its own linearised prediction, bands that hold
    # whatever the seed. The RMS over 6 offsets of an error with covariance C
    # has E[rms^2] = tr(C) / 6 = predicted^2; at worst (all of C along one
    # direction) rms^2 / predicted^2 is chi2_1, above 25 with probability 6e-7
    # per run (the emulated contacts' own error, under 0.05 mm, is small
    # beside the 1 mm noise).
    # Small errors prove nothing per run (chi2_1 is under 0.2^2 16% of the
    # time), but the six runs at 20 and 40 contacts draw different contacts:
    # all of them under 0.1 of their predictions (P(|z| < 0.1) = 8% each)
    # would say the noise was not added.
    assert np.all(error < 5 * predicted)
    assert np.max(error / predicted) > 0.1
    # Table 1's cell: per size in 70..130, the worst run; then the mean.
    worst = {}
    for r, e in zip(rows, error, strict=True):
        if 70 <= int(r["size"]) <= 130:
            worst[int(r["size"])] = max(worst.get(int(r["size"]), 0.0), e)
    ours, paper = float(np.mean(list(worst.values()))), float(PAPER_TABLE1[0, 1])
    # The cell itself is one draw of the noise (sizes 70 and 80 of a pool of
    # 80 share almost every contact): 0.18..1.31 of the paper's over 31 seeds,
    # so no band on it holds for every seed. What the same method expects at
    # the same noise is the runs' prediction: 0.42..0.53 of the paper's.
    expected = np.mean([p for r, p in zip(rows, predicted, strict=True) if int(r["size"]) >= 70])
    assert paper / 3 < expected < 3 * paper
    (line,) = [s for s in run.stdout.splitlines() if s.split()[:2] == ["0.0005", "0.0010"]]
    assert line.split()[2:] == [f"{ours:.5f}", f"{paper:.5f}", f"{ours / paper:.2f}"]
    assert "worst of 3 runs" in run.stdout and "pool of 80 emulated contacts" in run.stdout
    for name in ("figure2a_observability.png", "figure2b_error.png"):
        assert (tmp_path / "out" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_study_says_which_offsets_a_setup_cannot_identify(tmp_path, capsys):
    setup = tmp_path / "horizontal.toml"
    setup.write_text(
        '[robot]\nmodel = "ur5"\n[probe]\ntcp = [0.0, 0.0, 0.10]\nradius = 0.01\n'
        '[[planes]]\nname = "table"\npoint = [0.4, 0.0, 0.05]\nnormal = [0.0, 0.0, 1.0]\n'
        "size = [0.30, 0.30]\n"
    )
    assert run(["study", str(setup), "--quick", "--output-dir", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    assert "(4 identifiable offsets" in printed
    assert "note (RMS over the identifiable offsets only): joint 1:" in printed
    assert "joint 6: the probe centre lies on its axis" in printed


def test_the_studys_built_in_cell_is_the_example_cell():
    from service.commands.study import PAPER_CELL

    built_in = load_setup(PAPER_CELL)
    example = load_setup(CELL)
    np.testing.assert_array_equal(built_in.probe.tcp_in_flange, example.probe.tcp_in_flange)
    assert built_in.probe.radius == example.probe.radius
    assert built_in.robot.name == example.robot.name
    for a, b in zip(built_in.plates, example.plates, strict=True):
        np.testing.assert_array_equal(a.point, b.point)
        np.testing.assert_array_equal(a.normal, b.normal)
        assert a.size == b.size and a.name == b.name
