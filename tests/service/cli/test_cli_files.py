"""Files through the real command line: bad input exits 2 with the file and problem, writes nothing.

Each case runs the command line through its entry point, in-process
(:func:`hostile.zerocal`; the installed script as a process is
test_cli_process.py's), and checks the exit code, the message on stderr, and
the folder afterwards: no output file, no temporary file.
Option names are the common grammar's (``-n``, ``--true-offsets``, ``--cell sim``
by default).
"""

from __future__ import annotations

import errno
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from calibration.io import atomic
from calibration.io.export import calibrated_urdf
from calibration.models.robots import dh_model
from service.cli.main import run
from tests.support.hostile import zerocal
from tests.support.paths import ROOT

EXAMPLES = ROOT / "examples"
CELL_TEXT = (EXAMPLES / "cell.toml").read_text()
SAMPLES_TEXT = (EXAMPLES / "samples.csv").read_text()
# The example's contacts are the paper's noisy case: 100 of them predict 0.84-0.86 mm
# over the working volume, above the default bound of 0.5 mm. Where they are only
# valid input, a bound that suits that noise lets the solve succeed.
PAPER_BOUND = ("--max-tcp-error", "0.002")


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def refused(result: subprocess.CompletedProcess[str], *fragments: str) -> None:
    """Exit 2, nothing on stdout, one error line naming each fragment, no traceback."""
    assert result.returncode == 2, result.stderr
    assert result.stdout == ""
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in result.stderr, result.stderr


@pytest.fixture
def cell(tmp_path: Path) -> tuple[Path, Path]:
    """The example cell and its samples, copied into the test folder."""
    setup, samples = tmp_path / "cell.toml", tmp_path / "samples.csv"
    setup.write_text(CELL_TEXT)
    samples.write_text(SAMPLES_TEXT)
    return setup, samples


# ---------------------------------------------------------------------------
# Exports and outputs: all or nothing, links kept, non-files and inputs refused.


def test_exports_are_all_or_nothing(tmp_path: Path, cell) -> None:
    setup, samples = cell
    urdf = tmp_path / "calibrated.urdf"
    urdf.write_text("the previous export")
    (tmp_path / "offsets").mkdir()
    result = zerocal(
        "solve", setup, samples, *PAPER_BOUND,
        "--export-urdf", urdf, "--export-json", tmp_path / "offsets",
    )  # fmt: skip
    refused(result, str(tmp_path / "offsets"), "is a folder")
    assert urdf.read_text() == "the previous export"
    assert listing(tmp_path) == ["calibrated.urdf", "cell.toml", "offsets", "samples.csv"]
    assert listing(tmp_path / "offsets") == []


def test_an_export_onto_an_input_is_refused(tmp_path: Path, cell) -> None:
    setup, samples = cell
    result = zerocal("solve", setup, samples, *PAPER_BOUND, "--export-json", samples)
    refused(result, str(samples), "is also an input")
    assert samples.read_text() == SAMPLES_TEXT
    result = zerocal(
        "solve", setup, samples, *PAPER_BOUND,
        "--export-urdf", tmp_path / "a.urdf", "--export-json", setup,
    )  # fmt: skip
    refused(result, "is also an input")
    assert setup.read_text() == CELL_TEXT
    assert listing(tmp_path) == ["cell.toml", "samples.csv"]


def test_an_export_through_a_symlink_writes_its_target(tmp_path: Path, cell) -> None:
    setup, samples = cell
    (tmp_path / "versions").mkdir()
    target = tmp_path / "versions" / "v7.json"
    link = tmp_path / "current.json"
    link.symlink_to(target)
    result = zerocal("solve", setup, samples, *PAPER_BOUND, "--export-json", link)
    assert result.returncode == 0, result.stderr
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert '"convention": "q_model = q_read + offsets"' in target.read_text()
    assert listing(tmp_path / "versions") == ["v7.json"]


@pytest.mark.parametrize("kind", ["folder", "fifo", "missing folder"])
def test_synth_output_that_is_not_a_file_is_refused(tmp_path: Path, cell, kind: str) -> None:
    setup, _ = cell
    output = tmp_path / "out"
    if kind == "folder":
        output.mkdir()
        fragment = "is a folder"
    elif kind == "fifo":
        os.mkfifo(output)
        fragment = "is a FIFO"
    else:
        output = tmp_path / "no" / "out.csv"
        fragment = f"the folder {tmp_path / 'no'} does not exist"
    result = zerocal("synth", setup, "-n", "5", "-o", output)
    refused(result, str(output), fragment)
    if kind == "fifo":
        assert output.is_fifo()
    assert not [p for p in tmp_path.rglob("*") if p.name.endswith(".tmp")]


def test_synth_onto_its_setup_and_plan_onto_a_folder_are_refused(tmp_path: Path, cell) -> None:
    setup, _ = cell
    refused(zerocal("synth", setup, "-n", "5", "-o", setup), "is also an input")
    assert setup.read_text() == CELL_TEXT
    (tmp_path / "plan").mkdir()
    result = zerocal("plan", setup, "-n", "8", "--pool", "50", "-o", tmp_path / "plan")
    refused(result, "is a folder")
    assert listing(tmp_path) == ["cell.toml", "plan", "samples.csv"]


def test_full_disk_during_synth_exits_2_and_leaves_nothing(tmp_path: Path, cell, capsys):
    """ENOSPC while synth writes its file.

    In process (``service.cli.main.run``), because the fault is injected: no file
    system here can be filled on demand, so ``os.write`` fails as a full disk
    does. The files, temporary names and clean-up are real.
    """
    setup, _ = cell

    def disk_full(fd: int, data) -> int:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    output = tmp_path / "contacts.csv"
    original = atomic.os.write
    atomic.os.write = disk_full  # type: ignore[assignment]
    try:
        code = run(["synth", str(setup), "-n", "5", "-o", str(output)])
    finally:
        atomic.os.write = original
    assert code == 2
    err = capsys.readouterr().err
    assert str(output) in err and "No space left on device" in err
    assert listing(tmp_path) == ["cell.toml", "samples.csv"]


# ---------------------------------------------------------------------------
# Planned poses are not contacts.


def test_a_plan_is_refused_by_solve_and_a_contacts_file_by_probe(tmp_path: Path, cell) -> None:
    setup, samples = cell
    poses = tmp_path / "poses.csv"
    result = zerocal("plan", setup, "-n", "8", "--pool", "60", "-o", poses)
    assert result.returncode == 0, result.stderr
    refused(
        zerocal("solve", setup, poses),
        f"{poses}:1:",
        "planned-poses file from `zerocal plan`",
        "--poses",
    )
    result = zerocal("probe", setup, "--poses", samples, "-o", tmp_path / "c.csv")
    refused(result, f"{samples}:1:", "not a planned-poses file")
    assert listing(tmp_path) == ["cell.toml", "poses.csv", "samples.csv"]


# ---------------------------------------------------------------------------
# Files as people make them, numbers at the boundary.


def test_spreadsheet_csv_with_bom_and_padded_names_is_solved(tmp_path: Path, cell) -> None:
    setup, samples = cell
    lines = SAMPLES_TEXT.splitlines()
    padded = [lines[0]] + [
        f'" {row.split(",", 1)[0]} ",{row.split(",", 1)[1]}' for row in lines[1:]
    ]
    samples.write_bytes(b"\xef\xbb\xbf" + "\r\n".join(padded).encode() + b"\r\n")
    result = zerocal("solve", setup, samples, *PAPER_BOUND, "--json")
    assert result.returncode == 0, result.stderr
    assert '"plate0": {' in result.stdout


def test_line_numbers_after_a_quoted_multi_line_field(tmp_path: Path, cell) -> None:
    setup, samples = cell
    lines = SAMPLES_TEXT.splitlines()
    fields = lines[1].split(",")
    fields[2] = f'"{fields[2]}\n"'  # q2 quoted across lines 2-3 (still a number)
    lines[1] = ",".join(fields)
    fields = lines[5].split(",")
    fields[1] = "abc"  # the 6th record, on line 7
    lines[5] = ",".join(fields)
    samples.write_text("\n".join(lines) + "\n")
    refused(zerocal("solve", setup, samples), f"{samples}:7:", "q1='abc' is not a number")


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [
        ("normal = [0.0, -0.479, 0.878]", "normal = [0.0, 0.0, 1e-8]", "normal has length 1e-08"),
        ("normal = [0.0, -0.479, 0.878]", "normal = [1e300, 0.0, 1e300]", "outside [0.01, 100]"),
        ("tcp = [0.03, 0.0, 0.10]", "tcp = [30.0, 0.0, 100.0]", "metres expected"),
    ],
)
def test_implausible_setup_numbers_exit_2_with_the_line(tmp_path, cell, old, new, fragment):
    setup, samples = cell
    text = CELL_TEXT.replace(old, new)
    setup.write_text(text)
    line = next(i + 1 for i, each in enumerate(text.splitlines()) if each.startswith(new))
    refused(zerocal("solve", setup, samples), f"{setup}:{line}:", fragment)


def test_urdf_faults_name_the_file_and_joint(tmp_path: Path, cell) -> None:
    setup, samples = cell
    setup.write_text(CELL_TEXT.replace('model = "ur5"', 'urdf = "arm.urdf"'))
    urdf = calibrated_urdf(dh_model("ur5"), np.zeros(6))
    wrist = urdf.index('<axis xyz="', urdf.index('name="wrist_2_joint"'))
    end = urdf.index('"', wrist + len('<axis xyz="'))
    (tmp_path / "arm.urdf").write_text(urdf[:wrist] + '<axis xyz="0 0 0' + urdf[end:])
    refused(
        zerocal("solve", setup, samples),
        f"{setup}:5:",
        f"{tmp_path / 'arm.urdf'} joint 'wrist_2_joint': has axis 0 0 0",
    )
    (tmp_path / "arm.urdf").write_bytes(urdf.replace("ur5", "\u00e9ur5").encode("latin-1"))
    refused(zerocal("solve", setup, samples), f"{tmp_path / 'arm.urdf'}: not UTF-8 text")


def test_synth_on_a_pi_limited_arm_writes_readings_solve_accepts(tmp_path: Path, cell) -> None:
    """A URDF limited to +-pi: readings near the limit minus an offset used to leave it."""
    setup, _ = cell
    urdf = calibrated_urdf(dh_model("ur5"), np.zeros(6))
    urdf = re.sub(
        r'(lower|upper)="-?[0-9.]+"',
        lambda m: f'{m[1]}="{"-" if m[1] == "lower" else ""}3.14159265"',
        urdf,
    )
    (tmp_path / "arm.urdf").write_text(urdf)
    setup.write_text(CELL_TEXT.replace('model = "ur5"', 'urdf = "arm.urdf"'))
    contacts = tmp_path / "contacts.csv"
    result = zerocal(
        "synth",
        setup,
        "-n",
        "3000",
        "--true-offsets",
        "0.01,0.01,0.01,0.01,0.01,0.01",
        "--q-noise",
        "0.001",
        "--seed",
        "0",
        "-o",
        contacts,
    )
    assert result.returncode == 0, result.stderr
    solved = zerocal("solve", setup, contacts, "--json")
    assert solved.returncode == 0, solved.stderr
    assert '"verdict": {"ok": true' in solved.stdout
