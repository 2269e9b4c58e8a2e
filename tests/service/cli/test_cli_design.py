"""``zerocal plan`` and ``zerocal advise`` end to end through the CLI."""

from __future__ import annotations

import csv
import json
import re

import numpy as np

from calibration.io.samples import POSES_MARKER, load_poses
from calibration.io.setup import load_setup
from service.cli.main import run
from tests.support.cells import HORIZONTAL_AXIAL
from tests.support.paths import ROOT

ROOT = ROOT
CELL = ROOT / "examples" / "cell.toml"


def test_plan_writes_a_poses_csv_and_predicts_the_accuracy(tmp_path, capsys):
    out = tmp_path / "poses.csv"
    assert run(["plan", str(CELL), "-n", "30", "--pool", "800", "--seed", "2", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "wrote 30 poses (A-optimal)" in printed
    assert "predicted TCP error over the workspace" in printed
    with out.open() as handle:
        assert handle.readline() == POSES_MARKER + "\n"
        assert next(csv.reader(handle)) == ["plane", *(f"q{j}_nominal" for j in range(1, 7))]
    _, q = load_poses(out, load_setup(CELL))
    assert len(q) == 30 and len({tuple(row) for row in q.round(9)}) == 30


def test_plan_rejects_a_pool_smaller_than_the_plan(tmp_path, capsys):
    code = run(["plan", str(CELL), "--count", "30", "--pool", "10", "-o", str(tmp_path / "p.csv")])
    assert code == 2
    assert "--pool (10) must be at least -n/--count (30)" in capsys.readouterr().err
    assert not (tmp_path / "p.csv").exists()


def test_advise_json_says_joints_1_and_6_are_lost_on_a_horizontal_plate(tmp_path, capsys):
    setup = tmp_path / "cell.toml"
    setup.write_text(HORIZONTAL_AXIAL)
    assert run(["advise", str(setup), "--json"]) == 0
    advice = json.loads(capsys.readouterr().out)
    assert advice["identifiable"] == [False, True, True, True, True, False]
    assert advice["reasons"][0].startswith("joint 1: rotating about a vertical axis")
    assert advice["reasons"][1].startswith("joint 6: the probe centre lies on its axis")
    counts = [p["contacts"] for p in advice["predicted"]]
    assert counts == [10, 20, 30, 50, 100]
    for p in advice["predicted"]:
        assert 0 < p["chosen_rms_rad"] < p["random_rms_rad"]
        assert 0 < p["chosen_tcp_m"] < p["random_tcp_m"]
    # More contacts, smaller predicted error.
    assert np.all(np.diff([p["chosen_rms_rad"] for p in advice["predicted"]]) < 0)
    changes = {s["change"]: s["identifiable"] for s in advice["suggestions"]}
    off_axis = next(v for k, v in changes.items() if "off the flange axis" in k)
    assert off_axis[5] is True  # an off-axis probe makes joint 6 identifiable
    tilted = next(v for k, v in changes.items() if "second plate" in k)
    assert tilted[0] is True  # a tilted second plate makes joint 1 identifiable


def test_advise_table_on_the_example_cell(capsys):
    assert run(["advise", str(CELL)]) == 0
    printed = capsys.readouterr().out
    assert "identifiable offsets: joints 1, 2, 3, 4, 5, 6" in printed
    assert "what would help" in printed


def test_plan_refuses_fewer_contacts_than_unknowns_or_a_budget_that_holds_too_few(tmp_path, capsys):
    out = tmp_path / "p.csv"
    assert run(["plan", str(CELL), "-n", "3", "--pool", "300", "-o", str(out)]) == 2
    assert "3 contacts are fewer than the 6 unknowns" in capsys.readouterr().err
    assert run(["plan", str(CELL), "--budget-s", "10", "--pool", "300", "-o", str(out)]) == 2
    assert re.search(
        r"budget of 10.0 s allows \d contacts, fewer than the 6 unknowns", capsys.readouterr().err
    )
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
