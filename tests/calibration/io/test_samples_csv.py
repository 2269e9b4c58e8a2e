"""Loading and writing contact samples (CSV): every bad input is named."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone
from pathlib import Path

import numpy as np
import pytest

from calibration.errors import SamplesError
from calibration.io.atomic import OutputError
from calibration.io.samples import (
    POSES_MARKER,
    ContactSamples,
    PosesError,
    load_poses,
    load_samples,
    write_poses,
    write_samples,
)
from calibration.io.setup import load_setup
from tests.support.io_helpers import EXAMPLES, SETUP, check_error, write

# ---------------------------------------------------------------------------
# Contact samples.

HEADER = "plane,q1,q2,q3,q4,q5,q6"
POSES_HEADER = "plane,q1_nominal,q2_nominal,q3_nominal,q4_nominal,q5_nominal,q6_nominal"
ROW0 = "plate0,0.1,-1.2,1.0,-1.4,1.5,0.2"
ROW1 = "plate1,-0.3,-1.0,1.2,-1.6,-1.5,0.4"


@pytest.fixture
def cell_setup(tmp_path: Path):
    return load_setup(write(tmp_path, SETUP))


def write_csv(tmp_path: Path, lines: list[str]) -> Path:
    path = tmp_path / "samples.csv"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


W = "fx,fy,fz,tx,ty,tz"
WV = "1.0,2.0,-15.0,0.1,0.2,0.0"

# (lines, problem fragment, 1-based line of the error or None)
SAMPLES_CASES = {
    "unknown column": ([HEADER + ",colour", ROW0 + ",red"], "unknown column 'colour'", 1),
    "missing q column": (
        ["plane,q1,q2,q3,q5,q6", "plate0,0.1,-1.2,1.0,1.5,0.2"],
        "missing column 'q4'",
        1,
    ),
    "missing plane column": (["q1,q2,q3,q4,q5,q6", "0,0,0,0,0,0"], "missing column 'plane'", 1),
    "duplicate column": ([HEADER + ",q1", ROW0 + ",0.1"], "column 'q1' appears twice", 1),
    "too few fields": ([HEADER, ROW0, ROW1, "plate0,0.1,0.2"], "3 fields, the header has 7", 4),
    "too many fields after a blank line": (
        [HEADER, ROW0, "", ROW1 + ",9.0"],
        "8 fields, the header has 7",
        4,
    ),
    "non-number": (
        [HEADER, ROW0, "plate1,-0.3,abc,1.2,-1.6,-1.5,0.4"],
        "q2='abc' is not a number",
        3,
    ),
    "nan": ([HEADER, "plate1,-0.3,-1.0,nan,-1.6,-1.5,0.4", ROW0], "q3 is nan (must be finite)", 2),
    "inf": ([HEADER, ROW0, ROW1, "plate0,inf,0,0,0,0,0"], "q1 is inf (must be finite)", 4),
    "overflow to inf": ([HEADER, "plate0,0,0,0,0,0,1e999"], "q6 is 1e999 (must be finite)", 2),
    "unknown plane": ([HEADER, ROW0, "plate9,0,0,0,0,0,0"], "unknown plane 'plate9'", 3),
    "elbow outside limits": (
        [HEADER, ROW0, ROW1, "plate0,0.0,-1.0,4.0,0.0,0.0,0.0"],
        "q3=4 rad is outside the joint limits",
        4,
    ),
    "base outside limits": ([HEADER, "plate0,-6.5,-1.0,1.0,0.0,0.0,0.0"], "q1=-6.5 rad", 2),
    "partial wrench": (
        [HEADER + ",fx,fy,fz", ROW0 + ",1,2,3"],
        "give all six of fx,fy,fz,tx,ty,tz or none",
        1,
    ),
    "wrench non-number": (
        [f"{HEADER},{W}", f"{ROW0},{WV}", f"{ROW1},1,2,x,0,0,0"],
        "fz='x' is not a number",
        3,
    ),
    "bad time": ([HEADER + ",t", ROW0 + ",yesterday"], "t='yesterday' is not an ISO 8601 time", 2),
    "naive time": (
        [HEADER + ",t", ROW0 + ",2026-12-14T06:00:00Z", ROW1 + ",2026-12-14T06:01:00"],
        "t='2026-12-14T06:01:00' has no time zone",
        3,
    ),
    "empty file": ([], "empty file", 1),
    "header only": ([HEADER], "no contact rows after the header", None),
}


@pytest.mark.parametrize("case", sorted(SAMPLES_CASES))
def test_bad_samples_name_file_line_and_problem(tmp_path: Path, cell_setup, case: str) -> None:
    lines, fragment, line = SAMPLES_CASES[case]
    path = tmp_path / "samples.csv"
    path.write_text("".join(each + "\n" for each in lines), encoding="utf-8")
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, fragment, line)


def test_elbow_limit_names_the_joint_and_model(tmp_path: Path, cell_setup) -> None:
    path = write_csv(tmp_path, [HEADER, "plate0,0.0,-1.0,4.0,0.0,0.0,0.0"])
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    assert "q3=4" in info.value.problem
    assert "ur5" in info.value.problem
    # The same reading inside the limits of the other joints is accepted.
    path = write_csv(tmp_path, [HEADER, "plate0,4.0,-1.0,3.0,4.0,-4.0,6.0"])
    assert len(load_samples(path, cell_setup)) == 1


def test_missing_samples_file(tmp_path: Path, cell_setup) -> None:
    path = tmp_path / "none.csv"
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "cannot read", None)


def test_samples_not_utf8_is_a_samples_error(tmp_path: Path, cell_setup) -> None:
    path = tmp_path / "samples.csv"
    path.write_bytes((HEADER + "\n").encode() + b"plat\xe90,0,0,0,0,0,0\n")
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    assert info.value.source == str(path)


def test_header_with_spaces_and_column_order(tmp_path: Path, cell_setup) -> None:
    path = write_csv(
        tmp_path, ["q6, q5, q4, q3, q2, q1, plane", "0.6,0.5,0.4,0.3,0.2,0.1,plate1", ""]
    )
    samples = load_samples(path, cell_setup)
    np.testing.assert_array_equal(samples.q_read, [[0.1, 0.2, 0.3, 0.4, 0.5, 0.6]])
    np.testing.assert_array_equal(samples.plate_index, [1])
    assert samples.wrench is None
    assert samples.times is None


def random_samples(rng: np.random.Generator, n: int, *, wrench: bool, times: bool):
    start = datetime(2026, 12, 14, 6, 0, tzinfo=UTC)
    return ContactSamples(
        plate_index=rng.integers(0, 2, n),
        q_read=rng.uniform(-np.pi, np.pi, (n, 6)),
        wrench=rng.normal(0.0, 10.0, (n, 6)) if wrench else None,
        times=tuple(
            start + timedelta(seconds=float(s))
            for s in np.round(np.sort(rng.uniform(0, 3600, n)), 6)
        )
        if times
        else None,
    )


@pytest.mark.parametrize(("wrench", "times"), [(True, True), (False, False), (True, False)])
def test_write_then_load_round_trip(tmp_path: Path, cell_setup, wrench: bool, times: bool) -> None:
    original = random_samples(np.random.default_rng(5), 17, wrench=wrench, times=times)
    path = tmp_path / "out.csv"
    write_samples(path, original, cell_setup)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.toml", "out.csv"]
    loaded = load_samples(path, cell_setup)
    np.testing.assert_array_equal(loaded.plate_index, original.plate_index)
    np.testing.assert_array_equal(loaded.q_read, original.q_read)
    if wrench:
        np.testing.assert_array_equal(loaded.wrench, original.wrench)
    else:
        assert loaded.wrench is None
    if times:
        assert loaded.times == original.times
        assert all(t.utcoffset() == timedelta(0) for t in loaded.times)
    else:
        assert loaded.times is None


def test_round_trip_of_times_in_another_zone(tmp_path: Path, cell_setup) -> None:
    cet = timezone(timedelta(hours=1))
    stamp = datetime(2026, 12, 14, 7, 30, 15, 250000, tzinfo=cet)
    original = ContactSamples(plate_index=np.array([0]), q_read=np.zeros((1, 6)), times=(stamp,))
    path = tmp_path / "out.csv"
    write_samples(path, original, cell_setup)
    (loaded,) = load_samples(path, cell_setup).times
    assert loaded == stamp
    assert loaded.tzinfo == UTC
    assert loaded.hour == 6


def test_load_accepts_z_and_offsets(tmp_path: Path, cell_setup) -> None:
    path = write_csv(
        tmp_path,
        [HEADER + ",t", ROW0 + ",2026-12-14T06:00:00Z", ROW1 + ",2026-12-14T08:00:00+02:00"],
    )
    times = load_samples(path, cell_setup).times
    assert times == (datetime(2026, 12, 14, 6, tzinfo=UTC),) * 2


def test_example_samples_load() -> None:
    setup = load_setup(EXAMPLES / "cell.toml")
    samples = load_samples(EXAMPLES / "samples.csv", setup)
    assert len(samples) == 100
    assert np.all(setup.robot.within_limits(samples.q_read))


# ---------------------------------------------------------------------------
# Files as people make them.


def test_a_byte_order_mark_from_a_spreadsheet_is_read(tmp_path: Path, cell_setup) -> None:
    path = tmp_path / "samples.csv"
    path.write_bytes(b"\xef\xbb\xbf" + f"{HEADER}\r\n{ROW0}\r\n{ROW1}\r\n".encode())
    samples = load_samples(path, cell_setup)
    np.testing.assert_array_equal(samples.plate_index, [0, 1])


def test_line_numbers_stay_right_after_a_quoted_multi_line_field(tmp_path: Path, cell_setup):
    # Record 2 spans lines 2-3 (a quoted field with a line break): the bad
    # record after it is on line 5, though it is the 4th record.
    lines = [HEADER, '"plate0",0.1,"-1.2', '",1.0,-1.4,1.5,0.2', ROW1, "plate1,0,0,x,0,0,0"]
    path = write_csv(tmp_path, lines)
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "q3='x' is not a number", 5)
    # A record spanning lines is named by the line it starts on.
    lines = [HEADER, ROW0, '"plate1",0,0,"1', 'x",0,0,0', ROW1]
    path = write_csv(tmp_path, lines)
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "q3='1\\nx' is not a number", 3)


def test_line_number_after_a_multi_line_field_that_parses(tmp_path: Path, cell_setup) -> None:
    # A wrench value quoted across two lines parses ("1.0\n" is a number to float()).
    lines = [f"{HEADER},{W}", f'{ROW0},"1.0', '",2,3,4,5,6', f"{ROW1},{WV}", f"{ROW1},1,2,3,4,5"]
    path = write_csv(tmp_path, lines)
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "12 fields, the header has 13", 5)


def test_crlf_and_blank_lines_keep_line_numbers(tmp_path: Path, cell_setup) -> None:
    path = tmp_path / "samples.csv"
    path.write_bytes(f"{HEADER}\r\n\r\n{ROW0}\r\n\r\nplate0,0,0,0,0,0\r\n".encode())
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "6 fields, the header has 7", 5)


def test_not_utf8_names_the_line_and_byte(tmp_path: Path, cell_setup) -> None:
    path = tmp_path / "samples.csv"
    path.write_bytes(f"{HEADER}\n{ROW0}\n{ROW1}\n".encode() + b"plat\xe90,0,0,0,0,0,0\n")
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "not UTF-8 text: byte 0xe9", 4)


def test_nul_byte_and_stray_quote_are_samples_errors(tmp_path: Path, cell_setup) -> None:
    path = tmp_path / "samples.csv"
    path.write_bytes(f"{HEADER}\n{ROW0}\n".encode() + b"plate0,0\x00,0,0,0,0,0\n")
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "q1='0\\x00' is not a number", 3)
    path.write_text(f'{HEADER}\n"plate0"x,0,0,0,0,0,0\n')
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "not a valid CSV record", 2)


def test_semicolon_separated_file_says_so(tmp_path: Path, cell_setup) -> None:
    path = write_csv(tmp_path, [HEADER.replace(",", ";"), ROW0.replace(",", ";")])
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "separated by ';'", 1)


@pytest.mark.parametrize("written", [" plate0", "plate0 ", "\tplate0", "plate0\u00a0"])
def test_plate_names_are_stripped_in_the_samples(tmp_path: Path, cell_setup, written: str):
    path = write_csv(tmp_path, [HEADER, f'"{written}",0.1,-1.2,1.0,-1.4,1.5,0.2'])
    np.testing.assert_array_equal(load_samples(path, cell_setup).plate_index, [0])


@pytest.mark.parametrize("written", [" plate0", "plate0  ", "\u00a0plate0"])
def test_a_setup_name_with_spaces_is_reachable_from_the_samples(tmp_path: Path, written: str):
    """The one name rule: `" plate0"` in the setup is `plate0`, as in the samples."""
    setup = load_setup(write(tmp_path, SETUP.replace('"plate0"', f'"{written}"')))
    assert setup.plate_names == ("plate0", "plate1")
    for field in ("plate0", f'"{written}"', " plate0 "):
        path = write_csv(tmp_path, [HEADER, f"{field},0.1,-1.2,1.0,-1.4,1.5,0.2"])
        np.testing.assert_array_equal(load_samples(path, setup).plate_index, [0])


def test_unicode_forms_of_one_name_are_one_plate(tmp_path: Path) -> None:
    composed, decomposed = "plaque\u00e9", "plaquee\u0301"
    setup = load_setup(write(tmp_path, SETUP.replace('"plate0"', f'"{composed}"')))
    path = write_csv(tmp_path, [HEADER, f"{decomposed},0.1,-1.2,1.0,-1.4,1.5,0.2"])
    np.testing.assert_array_equal(load_samples(path, setup).plate_index, [0])


def test_a_name_with_quotes_round_trips(tmp_path: Path) -> None:
    setup = load_setup(write(tmp_path, SETUP.replace('"plate0"', "'pl\"ate 0'")))
    samples = ContactSamples(plate_index=np.array([0, 1]), q_read=np.zeros((2, 6)))
    path = tmp_path / "out.csv"
    write_samples(path, samples, setup)
    np.testing.assert_array_equal(load_samples(path, setup).plate_index, [0, 1])


# ---------------------------------------------------------------------------
# Planned poses are not contacts.


def test_poses_round_trip_with_the_marker_line(tmp_path: Path, cell_setup) -> None:
    rng = np.random.default_rng(3)
    plate_index = rng.integers(0, 2, 9)
    q = rng.uniform(-np.pi, np.pi, (9, 6))
    path = tmp_path / "poses.csv"
    write_poses(path, plate_index, q, cell_setup)
    assert path.read_text().splitlines()[:2] == [POSES_MARKER, POSES_HEADER]
    loaded_index, loaded_q = load_poses(path, cell_setup)
    np.testing.assert_array_equal(loaded_index, plate_index)
    np.testing.assert_array_equal(loaded_q, q)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.toml", "poses.csv"]


def test_the_samples_loader_refuses_a_poses_file_and_says_what_to_do(tmp_path, cell_setup):
    path = tmp_path / "poses.csv"
    write_poses(path, np.array([0]), np.zeros((1, 6)), cell_setup)
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "planned-poses file from `zerocal plan`", 1)
    assert "--poses" in info.value.problem
    assert "zerocal probe -o" in info.value.problem


def test_a_poses_file_saved_by_a_spreadsheet_is_still_refused_as_samples(tmp_path, cell_setup):
    path = tmp_path / "poses.csv"
    path.write_bytes(b"\xef\xbb\xbf" + f'"{POSES_MARKER}"\r\n{POSES_HEADER}\r\n{ROW0}\r\n'.encode())
    with pytest.raises(SamplesError, match="planned-poses file"):
        load_samples(path, cell_setup)
    assert len(load_poses(path, cell_setup)[1]) == 1


def test_a_poses_file_that_lost_its_marker_line_is_still_refused_as_samples(tmp_path, cell_setup):
    # E.g. `tail -n +2 poses.csv`: the nominal columns still say what the file is.
    path = write_csv(tmp_path, [POSES_HEADER, ROW0])
    with pytest.raises(SamplesError) as info:
        load_samples(path, cell_setup)
    check_error(info, path, "planned-poses file from `zerocal plan`", 1)


def test_the_poses_loader_refuses_a_contacts_file(tmp_path: Path, cell_setup) -> None:
    path = write_csv(tmp_path, [HEADER, ROW0])
    with pytest.raises(PosesError) as info:
        load_poses(path, cell_setup)
    check_error(info, path, "not a planned-poses file", 1)


POSES_CASES = {
    "no header": ([POSES_MARKER], "the header plane,q1_nominal,...,q6_nominal is missing", 2),
    "contacts header": ([POSES_MARKER, HEADER, ROW0], "unknown column 'q1'", 2),
    "wrench column": (
        [POSES_MARKER, f"{POSES_HEADER},{W}", f"{ROW0},{WV}"],
        "unknown column 'fx'",
        2,
    ),
    "no rows": ([POSES_MARKER, POSES_HEADER], "no pose rows after the header", None),
    "unknown plane": (
        [POSES_MARKER, POSES_HEADER, ROW0, "plate7,0,0,0,0,0,0"],
        "unknown plane",
        4,
    ),
    "outside limits": (
        [POSES_MARKER, POSES_HEADER, ROW1, "plate0,0,0,3.5,0,0,0"],
        "q3=3.5 rad is outside the joint limits",
        4,
    ),
    "empty": ([], "empty file", 1),
}


@pytest.mark.parametrize("case", sorted(POSES_CASES))
def test_bad_poses_name_file_line_and_problem(tmp_path: Path, cell_setup, case: str) -> None:
    lines, fragment, line = POSES_CASES[case]
    path = tmp_path / "poses.csv"
    path.write_text("".join(each + "\n" for each in lines), encoding="utf-8")
    with pytest.raises(PosesError) as info:
        load_poses(path, cell_setup)
    check_error(info, path, fragment, line)


# ---------------------------------------------------------------------------
# Streaming and outputs.


def test_chunks_are_written_as_one_file(tmp_path: Path, cell_setup) -> None:
    rng = np.random.default_rng(8)
    chunks = [random_samples(rng, n, wrench=True, times=False) for n in (5, 0, 7)]
    path = tmp_path / "out.csv"
    assert write_samples(path, iter(chunks), cell_setup) == 12
    loaded = load_samples(path, cell_setup)
    np.testing.assert_array_equal(loaded.q_read, np.concatenate([c.q_read for c in chunks]))
    np.testing.assert_array_equal(loaded.wrench, np.concatenate([c.wrench for c in chunks]))


def test_writing_samples_onto_an_input_or_a_folder_is_refused(tmp_path: Path, cell_setup):
    samples = random_samples(np.random.default_rng(1), 3, wrench=False, times=False)
    with pytest.raises(OutputError, match="is also an input"):
        write_samples(tmp_path / "cell.toml", samples, cell_setup, inputs=[tmp_path / "cell.toml"])
    with pytest.raises(OutputError, match="is a folder"):
        write_samples(tmp_path, samples, cell_setup)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.toml"]


def test_rows_are_parsed_into_flat_arrays(tmp_path: Path, cell_setup) -> None:
    rng = np.random.default_rng(2)
    original = random_samples(rng, 3000, wrench=False, times=False)
    path = tmp_path / "out.csv"
    write_samples(path, original, cell_setup)
    loaded = load_samples(path, cell_setup)
    assert loaded.q_read.dtype == float and loaded.q_read.flags.c_contiguous
    np.testing.assert_array_equal(loaded.q_read, original.q_read)
    np.testing.assert_array_equal(loaded.plate_index, original.plate_index)
