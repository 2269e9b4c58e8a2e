"""The command grammar: help texts, defaults, version, option checks, --json on every command."""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np
import pytest

from service.cli.main import build_parser, run
from tests.support.paths import ROOT

ROOT = ROOT
CELL = ROOT / "examples" / "cell.toml"
COMMANDS = (
    "solve",
    "synth",
    "plan",
    "probe",
    "calibrate",
    "study",
    "advise",
    "ur-model",
    "db",
    "robot",
    "serve",
    "demo",
    "token",
)


def subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def bad_option(capsys, argv: list[str], option: str) -> str:
    with pytest.raises(SystemExit) as info:
        run(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}" in err, err
    assert "Traceback" not in err
    return err


def strict_json(text: str) -> dict:
    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not JSON")

    assert text.endswith("\n") and text.count("\n") == 1, text
    doc = json.loads(text, parse_constant=refuse)
    assert isinstance(doc, dict)
    return doc


def test_every_command_and_every_option_has_a_help_text():
    found = subparsers()
    assert set(found) == set(COMMANDS)
    while found:
        name, parser = found.popitem()
        assert parser.description, name
        for action in parser._actions:
            assert action.help and action.help.strip(), (name, action.dest)
            if isinstance(action, argparse._SubParsersAction):  # zerocal db SUBCOMMAND
                found.update({f"{name} {sub}": p for sub, p in action.choices.items()})


def test_help_shows_the_defaults_and_the_noise_defaults_differ_on_purpose(capsys):
    with pytest.raises(SystemExit):
        run(["plan", "--help"])
    plan = " ".join(capsys.readouterr().out.split())
    assert "(default: 0.0005)" in plan and "(default: 0.001)" in plan
    assert "the paper's +-0.0005 rad, +-0.001 m uniform" in plan
    assert "(default: 30)" in plan and "(default: 5000)" in plan
    with pytest.raises(SystemExit):
        run(["solve", "--help"])
    solve = " ".join(capsys.readouterr().out.split())
    assert "default: none, the scale is estimated from the residuals" in solve
    assert "(default: None)" not in solve and "(default: False)" not in solve


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        run(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == "zerocal 0.1.0\n"


@pytest.mark.parametrize("value", ["inf", "nan", "1e300", "1e-300", "-0.001", "0", "abc"])
@pytest.mark.parametrize("command", ["solve", "plan", "advise"])
def test_implausible_noise_is_an_option_error(tmp_path, capsys, command, value):
    argv = [command, str(CELL)]
    argv += [str(ROOT / "examples" / "samples.csv")] if command == "solve" else []
    argv += ["-o", str(tmp_path / "p.csv")] if command == "plan" else []
    err = bad_option(capsys, [*argv, "--q-noise", value], "--q-noise")
    assert value in err
    bad_option(capsys, [*argv, "--p-noise", value], "--p-noise")
    assert not (tmp_path / "p.csv").exists()


@pytest.mark.parametrize("value", ["inf", "nan", "1e300", "-1"])
def test_synth_takes_zero_noise_but_not_implausible_noise(tmp_path, capsys, value):
    out = tmp_path / "x.csv"
    bad_option(capsys, ["synth", str(CELL), "--q-noise", value, "-o", str(out)], "--q-noise")
    assert not out.exists()
    assert run(["synth", str(CELL), "-n", "3", "--q-noise", "0", "-o", str(out)]) == 0


@pytest.mark.parametrize("port", ["0", "70000", "abc", "-5"])
def test_a_bad_port_exits_2(tmp_path, capsys, port):
    out = tmp_path / "c.urdf"
    argv = ["ur-model", "127.0.0.1", "--family", "ur5", "--port", port, "-o", str(out)]
    bad_option(capsys, argv, "--port")
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["probe", str(CELL), "-n", "0", "-o", "x.csv"], "-n/--count"),
        (["calibrate", str(CELL), "-n", "100000"], "-n/--count"),
        (["plan", str(CELL), "--pool", "10000000", "-o", "x.csv"], "--pool"),
        (["synth", str(CELL), "--seed", "-1", "-o", "x.csv"], "--seed"),
        (["synth", str(CELL), "--cone", "0", "-o", "x.csv"], "--cone"),
        (["plan", str(CELL), "--budget-s", "nan", "-o", "x.csv"], "--budget-s"),
        (["ur-model", "h", "--family", "ur5", "--timeout", "inf", "-o", "x"], "--timeout"),
        (["synth", str(CELL), "--true-offsets", "9,0,0,0,0,0", "-o", "x.csv"], "--true-offsets"),
        (["calibrate", str(CELL), "--cell", "ur"], "--cell"),
    ],
)
def test_numbers_are_checked_at_the_option(capsys, argv, option):
    bad_option(capsys, argv, option)


def test_poses_and_random_are_mutually_exclusive(tmp_path, capsys):
    argv = ["probe", str(CELL), "--poses", str(tmp_path / "p.csv"), "--random", "-o", "x.csv"]
    err = bad_option(capsys, argv, "--random")
    assert "not allowed with argument --poses" in err


def test_json_output_of_synth_plan_and_advise(tmp_path, capsys):
    samples = tmp_path / "x.csv"
    assert run(["synth", str(CELL), "-n", "7", "-o", str(samples), "--json"]) == 0
    captured = capsys.readouterr()
    assert strict_json(captured.out) == {"output": str(samples), "contacts": 7}
    assert captured.err == ""

    poses = tmp_path / "poses.csv"
    assert run(["plan", str(CELL), "-n", "12", "--pool", "300", "-o", str(poses), "--json"]) == 0
    captured = capsys.readouterr()
    doc = strict_json(captured.out)
    assert captured.err == ""
    assert doc["poses"] == 12 and doc["output"] == str(poses) and doc["criterion"] == "A"
    assert doc["identifiable"] == [True] * 6 and all(s > 0 for s in doc["std"])
    assert 0 < doc["predicted_tcp_error_m"] < 0.01 and doc["cell_time_s"] > 0

    assert run(["advise", str(CELL), "--json"]) == 0
    assert strict_json(capsys.readouterr().out)["identifiable"] == [True] * 6


def test_probe_json_and_no_progress_when_stderr_is_not_a_terminal(tmp_path, capsys):
    out = tmp_path / "contacts.csv"
    assert run(["probe", str(CELL), "--random", "-n", "5", "-o", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""  # a log file gets no carriage-return bars
    doc = strict_json(captured.out)
    assert doc["output"] == str(out) and doc["contacts"] == 5 and doc["failed_poses"] == []
    assert doc["cell_time_s"] > 0 and out.is_file()


def test_cell_sim_is_the_default_and_can_be_named(tmp_path, capsys):
    out = tmp_path / "contacts.csv"
    assert run(["probe", str(CELL), "--cell", "sim", "--random", "-n", "3", "-o", str(out)]) == 0
    assert "wrote 3 contacts" in capsys.readouterr().out


def test_study_json(tmp_path, capsys):
    assert run(["study", "--quick", "--output-dir", str(tmp_path), "--json"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    doc = strict_json(captured.out)
    assert doc["identifiable"] == 6 and doc["runs"] == 12
    # --quick runs one cell of the grid: q 0.0005 rad, p 0.001 m; its value is
    # what the runs written beside it give (per size in 70..130 the worst run, then the mean).
    filled = [(i, j) for i, row in enumerate(doc["table1_rad"]) for j, v in enumerate(row) if v]
    assert filled == [(0, 1)]
    with (tmp_path / "study_runs.csv").open() as handle:
        rows = [r for r in csv.DictReader(handle) if 70 <= int(r["size"]) <= 130]
    worst = {
        size: max(float(r["rms_error_rad"]) for r in rows if int(r["size"]) == size)
        for size in {int(r["size"]) for r in rows}
    }
    assert doc["table1_rad"][0][1] == pytest.approx(float(np.mean(list(worst.values()))), rel=1e-12)
    assert sorted(Path(f).name for f in doc["files"]) == [
        "figure2a_observability.png",
        "figure2b_error.png",
        "study_runs.csv",
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(Path(f).name for f in doc["files"])
