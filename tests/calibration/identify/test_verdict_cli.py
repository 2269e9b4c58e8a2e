"""The verdict through the real command line: ``zerocal solve ... --json`` on hostile files.

The exit code of an untrusted result belongs to the CLI's table (9); these
tests read the verdict in the JSON and accept either 0 or 9 as the code.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests.support.hostile import zerocal
from tests.support.verdict_cases import EXAMPLES, SAMPLES, hostile_setups, twice

CELL = EXAMPLES / "cell.toml"
NOISE_ARGS = ("--q-noise", "0.0005", "--p-noise", "0.001")
# The example's contacts are the paper's noisy case (+-0.5 mrad, +-1 mm): 100 of them
# predict 0.84-0.86 mm over the working volume, above the default bound of 0.5 mm.
PAPER_BOUND = ("--max-tcp-error", "0.002")


def zerocal_solve(setup: Path, samples: Path, *extra: str) -> subprocess.CompletedProcess:
    # In-process through the entry point (the script as a process: test_cli_process.py).
    return zerocal("solve", setup, samples, "--json", *extra)


def verdict_of(run: subprocess.CompletedProcess) -> dict:
    assert run.returncode in (0, 9), run.stderr
    return json.loads(run.stdout)["verdict"]


@pytest.mark.parametrize("noise", [NOISE_ARGS, ()], ids=["paper-noise", "estimated-noise"])
def test_the_example_is_trusted_only_to_a_bound_that_suits_its_noise(tmp_path, noise):
    exports = ("--export-json", tmp_path / "o.json")
    run = zerocal_solve(CELL, SAMPLES, *noise, *exports)
    assert run.returncode == 9
    verdict = verdict_of(run)
    assert verdict["ok"] is False
    (why,) = verdict["reasons"]
    assert why.startswith("the predicted TCP error over the working volume is 0.8")
    assert "above the bound 0.5 mm: these contacts do not cover the workspace" in why
    assert 0.5 < json.loads(run.stdout)["tcp_error_predicted_mm"] < 2
    assert run.stderr.rstrip("\n").endswith("; nothing exported")
    assert list(tmp_path.iterdir()) == []
    trusted = zerocal_solve(CELL, SAMPLES, *noise, *PAPER_BOUND, *exports)
    assert trusted.returncode == 0, trusted.stderr
    assert verdict_of(trusted) == {"ok": True, "reasons": []}
    assert [p.name for p in tmp_path.iterdir()] == ["o.json"]


@pytest.mark.parametrize(
    ("case", "extra", "words"),
    [
        ("moved", NOISE_ARGS, "times the noise model"),
        # Without a noise model auto takes the geometric level, which absorbs the
        # plate by moving a placement 13 prior std: refused as no real arm's.
        ("moved", (), "does not fit the contacts"),
        ("prior", ("--prior-offsets", "3,3,3,3,3,3"), "above the bound 0.01 rad"),
        ("twice", NOISE_ARGS, "rows repeat earlier rows bit for bit (row 100 = row 0"),
    ],
    ids=["plate-2cm-off-noise", "plate-2cm-off", "prior-3-rad", "file-twice"],
)
def test_hostile_inputs_end_not_ok_in_the_json(tmp_path, case, extra, words):
    setups = hostile_setups(tmp_path)
    setup = setups.get(case, CELL)
    samples = twice(tmp_path) if case == "twice" else SAMPLES
    # With a bound that suits the paper's noise: not ok for the case's fault alone.
    verdict = verdict_of(zerocal_solve(setup, samples, *extra, *PAPER_BOUND))
    assert verdict["ok"] is False
    assert any(words in reason for reason in verdict["reasons"]), verdict["reasons"]


@pytest.mark.parametrize("level", ["inf", "1e300", "1e-300", "nan"])
def test_implausible_noise_levels_are_bad_input_at_the_cli(level):
    for option in ("--q-noise", "--p-noise"):
        run = zerocal_solve(CELL, SAMPLES, option, level)
        assert run.returncode == 2, run.stderr
        assert run.stdout == ""
        assert f"argument {option}" in run.stderr
        assert "Traceback" not in run.stderr


def test_copies_of_one_contact_are_too_few_distinct_poses_at_the_cli(tmp_path):
    lines = SAMPLES.read_text().splitlines()
    copies = tmp_path / "copies.csv"
    copies.write_text("\n".join([lines[0]] + [lines[1]] * 12) + "\n")
    run = zerocal_solve(CELL, copies, *NOISE_ARGS)
    assert run.returncode == 3, run.stderr
    assert "12 contacts hold 1 distinct poses" in run.stderr


def test_a_normal_of_1e_8_is_bad_input_through_the_cli(tmp_path):
    run = zerocal_solve(hostile_setups(tmp_path)["flat"], SAMPLES)
    assert run.returncode == 2
    assert "normal has length 1e-08" in run.stderr
    assert run.stdout == ""
