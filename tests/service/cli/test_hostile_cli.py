"""Issue 7's hostile user, bullet by bullet, through the ``zerocal`` command line.

Each test runs the entry point (in-process, :func:`hostile.zerocal`; as the
installed script's process where a limit is set in the child) and checks the
exit code, the message (one line on stderr, naming what was wrong) and what
the run left on disk: no output file, no ``.tmp``, inputs unchanged. The
grammar (--help, --json, closed stdout) is in test_hostile_cli_grammar.py.
"""

from __future__ import annotations

import os
import re
import resource
import signal

import numpy as np
import pytest

from calibration.identify.noise import QUANTISATION_NOISE, NoiseModel
from calibration.identify.observability import predicted_covariance
from calibration.io.samples import load_samples
from calibration.io.setup import load_setup
from tests.support.hostile import (
    CELL,
    NOISE,
    SAMPLES,
    error_line,
    files_in,
    script,
    setup_file,
    zerocal,
)

TRUE = "0.004,-0.003,0.005,-0.002,0.003,-0.004"
TRUE_OFFSETS = np.array([float(v) for v in TRUE.split(",")])
# The example's contacts are the paper's noisy case: 100 of them predict 0.84-0.86 mm
# over the working volume, above the default bound of 0.5 mm. Where they are only
# valid input, a bound that suits that noise lets the solve succeed.
PAPER_BOUND = ("--max-tcp-error", "0.002")


def _json(run):
    import json

    assert run.stdout.count("\n") == 1, run.stdout
    return json.loads(run.stdout)


# -- Honest answers to bad data ------------------------------------------------------------


def test_planned_poses_given_to_solve_are_refused_and_nothing_is_exported(tmp_path):
    plan = zerocal("plan", CELL, "-n", "12", "--pool", "300", "-o", "poses.csv", cwd=tmp_path)
    assert plan.returncode == 0, plan.stderr
    run = zerocal("solve", CELL, "poses.csv", "--export-json", "o.json", cwd=tmp_path)
    assert run.returncode == 2 and run.stdout == ""
    line = error_line(run, "solve")
    assert "poses.csv:1: this is a planned-poses file from `zerocal plan`" in line
    assert "zerocal probe --poses" in line and "zerocal probe -o" in line
    assert files_in(tmp_path) == {"poses.csv"}


def test_twelve_copies_of_one_contact_are_too_few_distinct_poses_with_both_counts(tmp_path):
    header, first = SAMPLES.read_text().splitlines()[:2]
    (tmp_path / "copies.csv").write_text("\n".join([header, *[first] * 12]) + "\n")
    run = zerocal("solve", CELL, "copies.csv", *NOISE, "--export-json", "o.json", cwd=tmp_path)
    assert run.returncode == 3 and run.stdout == ""
    assert "12 contacts hold 1 distinct poses" in error_line(run, "solve")
    assert files_in(tmp_path) == {"copies.csv"}


def test_an_exact_fit_without_a_noise_model_reports_no_near_zero_std(tmp_path):
    # Ten exact contacts: the fewest distinct poses the six offsets are allowed
    # (6 + the margin of 4); nine are refused. The residuals are ~0, so the
    # std can only come from the floor: the readings' rounding to an encoder
    # count, which unweighted least squares meets within a factor 2.
    synth = ("synth", CELL, "--true-offsets", TRUE, "--seed", "3")
    assert zerocal(*synth, "-n", "10", "-o", "ten.csv", cwd=tmp_path).returncode == 0
    assert zerocal(*synth, "-n", "9", "-o", "nine.csv", cwd=tmp_path).returncode == 0
    nine = zerocal("solve", CELL, "nine.csv", "--json", cwd=tmp_path)
    assert nine.returncode == 3 and nine.stdout == ""
    assert "9 contacts hold 9 distinct poses" in error_line(nine, "solve")
    assert "need at least 10" in nine.stderr

    run = zerocal("solve", CELL, "ten.csv", "--json", cwd=tmp_path)
    assert run.returncode in (0, 9), run.stderr
    doc = _json(run)
    assert doc["residual_rms_m"] < 1e-9  # an exact fit
    setup = load_setup(CELL)
    samples = load_samples(tmp_path / "ten.csv", setup)
    implied, _ = predicted_covariance(
        setup, samples.q_read + TRUE_OFFSETS, samples.plate_index, QUANTISATION_NOISE
    )
    np.testing.assert_array_less(0.5 * np.sqrt(np.diag(implied)), doc["std"])
    assert min(doc["std"]) > 1e-6  # not the 1e-13 of an unfloored exact fit


def test_with_a_noise_model_the_std_of_an_exact_fit_is_the_models(tmp_path):
    assert (
        zerocal("synth", CELL, "-n", "40", "--true-offsets", TRUE, "-o", "x.csv", cwd=tmp_path)
    ).returncode == 0
    args = ("--q-noise", "0.0001", "--p-noise", "0.0001", "--noise", "gauss", "--json")
    doc = _json(zerocal("solve", CELL, "x.csv", *args, cwd=tmp_path))
    setup = load_setup(CELL)
    samples = load_samples(tmp_path / "x.csv", setup)
    implied, _ = predicted_covariance(
        setup,
        samples.q_read + np.array(doc["offsets"]),
        samples.plate_index,
        NoiseModel(1e-4, 1e-4),
    )
    np.testing.assert_allclose(doc["std"], np.sqrt(np.diag(implied)), rtol=1e-6)
    assert doc["verdict"] == {"ok": True, "reasons": []}


def test_an_estimated_plate_with_too_few_contacts_is_refused_by_name(tmp_path):
    setup = setup_file(
        tmp_path, "est.toml", ("size = [0.30, 0.30]", "size = [0.30, 0.30]\nestimate = true")
    )
    assert zerocal("synth", setup, "-n", "40", "-o", "all.csv", cwd=tmp_path).returncode == 0
    lines = (tmp_path / "all.csv").read_text().splitlines()
    (tmp_path / "six.csv").write_text("\n".join(lines[:7]) + "\n")  # 6 distinct poses
    run = zerocal("solve", "est.toml", "six.csv", "--export-json", "o.json", cwd=tmp_path)
    assert run.returncode == 3 and run.stdout == ""
    line = error_line(run, "solve")
    assert "plate0" in line and "distinct poses" in line
    assert files_in(tmp_path) == {"est.toml", "all.csv", "six.csv"}


def test_the_verdict_is_printed_and_in_the_json(tmp_path):
    # At the default bound (0.5 mm) the paper's noise is not enough: the verdict says
    # the contacts do not cover the workspace, exit 9, nothing exported.
    exports = ("--export-urdf", "o.urdf", "--export-json", "o.json")
    text = zerocal("solve", CELL, SAMPLES, *NOISE, *exports, cwd=tmp_path)
    assert text.returncode == 9 and "verdict: NOT trustworthy" in text.stdout
    line = error_line(text, "solve")
    assert "the predicted TCP error over the working volume is 0.8" in line
    assert "do not cover the workspace" in line and line.endswith("; nothing exported")
    run = zerocal("solve", CELL, SAMPLES, *NOISE, *exports, "--json", cwd=tmp_path)
    assert run.returncode == 9
    doc = _json(run)
    assert doc["verdict"]["ok"] is False
    (why,) = doc["verdict"]["reasons"]
    assert "the predicted TCP error over the working volume" in why
    assert "do not cover the workspace" in why
    assert 0.5 < doc["tcp_error_predicted_mm"] < 2
    assert files_in(tmp_path) == set()
    # With a bound that suits that noise the same contacts are trusted, and exported.
    text = zerocal("solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND, cwd=tmp_path)
    assert text.returncode == 0 and "verdict: ok" in text.stdout
    run = zerocal("solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND, *exports, "--json", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    doc = _json(run)
    assert doc["verdict"] == {"ok": True, "reasons": []}
    assert files_in(tmp_path) == {"o.urdf", "o.json"}


# -- A result that cannot be trusted -------------------------------------------------------


@pytest.mark.parametrize(
    ("case", "extra", "words"),
    [
        ("plate-2cm-off", NOISE, "times the noise model"),
        ("prior-3-rad", ("--prior-offsets", "3,3,3,3,3,3"), "above the bound 0.01 rad"),
    ],
)
def test_an_untrustworthy_result_exits_9_and_exports_only_when_asked(tmp_path, case, extra, words):
    extra = (*extra, *PAPER_BOUND)  # untrustworthy for the case's fault, not the noise
    setup = CELL
    if case == "plate-2cm-off":
        setup = setup_file(
            tmp_path, "moved.toml", ("point = [0.0, -0.45, 0.10]", "point = [0.0, -0.45, 0.12]")
        )
    inputs = files_in(tmp_path)
    exports = ("--export-urdf", "o.urdf", "--export-json", "o.json")
    run = zerocal("solve", setup, SAMPLES, *extra, *exports, cwd=tmp_path)
    assert run.returncode == 9 and "joint" in run.stdout  # the table is still shown
    line = error_line(run, "solve")
    assert line.startswith("zerocal solve: result not trustworthy: ") and words in line
    assert line.endswith("; nothing exported")
    assert files_in(tmp_path) == inputs
    anyway = zerocal("solve", setup, SAMPLES, *extra, *exports, "--export-anyway", cwd=tmp_path)
    assert anyway.returncode == 9
    assert error_line(anyway, "solve").endswith("exported anyway (--export-anyway)")
    assert files_in(tmp_path) == inputs | {"o.urdf", "o.json"}


def test_a_normal_of_1e_8_is_bad_input_naming_the_file_and_line(tmp_path):
    setup_file(tmp_path, "flat.toml", ("normal = [0.0, -0.479, 0.878]", "normal = [0, 0, 1e-8]"))
    run = zerocal("solve", "flat.toml", SAMPLES, "--export-json", "o.json", cwd=tmp_path)
    assert run.returncode == 2 and run.stdout == ""
    assert "flat.toml:14: planes[0].normal has length 1e-08" in error_line(run, "solve")
    assert files_in(tmp_path) == {"flat.toml"}


# -- Exports ----------------------------------------------------------------------------------


def test_exports_are_all_or_nothing(tmp_path):
    (tmp_path / "folder").mkdir()
    for bad in ("folder", "missing/o.json"):
        run = zerocal(
            "solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND,
            "--export-urdf", "o.urdf", "--export-json", bad, cwd=tmp_path,
        )  # fmt: skip
        assert run.returncode == 2 and bad.split("/")[0] in error_line(run, "solve")
        assert files_in(tmp_path) == set()  # the URDF was not left behind


def test_writing_through_a_symlink_writes_its_target_and_keeps_the_link(tmp_path):
    (tmp_path / "target.json").write_text("old")
    (tmp_path / "link.json").symlink_to("target.json")
    run = zerocal(
        "solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND, "--export-json", "link.json", cwd=tmp_path
    )
    assert run.returncode == 0, run.stderr
    assert (tmp_path / "link.json").is_symlink()
    assert os.readlink(tmp_path / "link.json") == "target.json"
    assert '"convention": "q_model = q_read + offsets"' in (tmp_path / "target.json").read_text()
    assert files_in(tmp_path) == {"link.json", "target.json"}


def test_a_fifo_a_device_or_a_folder_is_refused_never_replaced(tmp_path):
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "folder").mkdir()
    for target, kind in (
        ("fifo", "a FIFO (named pipe)"),
        (os.devnull, "a device"),
        ("folder", "a folder"),
    ):
        run = zerocal(
            "solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND, "--export-json", target, cwd=tmp_path
        )
        assert run.returncode == 2 and f"is {kind}, not a file" in error_line(run, "solve")
    assert (tmp_path / "fifo").is_fifo() and (tmp_path / "folder").is_dir()
    assert os.path.exists(os.devnull) and not os.path.isfile(os.devnull)
    assert files_in(tmp_path) == {"fifo"}


def test_an_output_that_is_an_input_is_refused_by_any_name(tmp_path):
    (tmp_path / "s.csv").write_bytes(SAMPLES.read_bytes())
    (tmp_path / "c.toml").write_bytes(CELL.read_bytes())
    (tmp_path / "alias.csv").symlink_to("s.csv")
    os.link(tmp_path / "s.csv", tmp_path / "hard.csv")
    for option, name in (
        ("--export-json", "./s.csv"),
        ("--export-json", "alias.csv"),
        ("--export-json", "hard.csv"),
        ("--export-urdf", "c.toml"),
    ):
        run = zerocal("solve", "c.toml", "s.csv", *NOISE, *PAPER_BOUND, option, name, cwd=tmp_path)
        assert run.returncode == 2 and "is also an input" in error_line(run, "solve"), name
    assert (tmp_path / "s.csv").read_bytes() == SAMPLES.read_bytes()
    assert (tmp_path / "c.toml").read_bytes() == CELL.read_bytes()
    assert files_in(tmp_path) == {"s.csv", "c.toml", "alias.csv", "hard.csv"}


def test_two_exports_to_one_file_are_refused(tmp_path):
    (tmp_path / "link.json").symlink_to("o.json")
    for urdf in ("o.json", "./o.json", "link.json"):
        run = zerocal(
            "solve", CELL, SAMPLES, *NOISE, "--export-json", "o.json", "--export-urdf", urdf,
            cwd=tmp_path,
        )  # fmt: skip
        assert run.returncode == 2 and "two exports name the same file" in error_line(run, "solve")
    assert files_in(tmp_path) == {"link.json"}


@pytest.mark.parametrize(
    "argv",
    [
        ("synth", CELL, "-n", "10"),
        ("plan", CELL, "-n", "8", "--pool", "300"),
        ("probe", CELL, "-n", "3", "--random"),
    ],
    ids=["synth", "plan", "probe"],
)
def test_the_samples_writers_refuse_a_folder_and_leave_no_tmp(tmp_path, argv):
    (tmp_path / "out").mkdir()
    run = zerocal(*argv, "-o", "out", cwd=tmp_path)
    assert run.returncode == 2 and "out: is a folder, not a file" in error_line(run, argv[0])
    assert files_in(tmp_path) == set()


def _full_disk_at_4_kib() -> None:
    # A file-size limit makes write() fail with EFBIG as a full disk fails with
    # ENOSPC: the real writer meets a real OSError half way through its file.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))


@pytest.mark.parametrize(
    "argv",
    [("synth", CELL, "-n", "2000"), ("probe", CELL, "-n", "40", "--random")],
    ids=["synth", "probe"],
)
def test_a_disk_that_fills_half_way_is_a_clear_error_and_leaves_no_tmp(tmp_path, argv):
    # A process: the limit is set in the child, not in the test's own process.
    run = script(*argv, "-o", "out.csv", cwd=tmp_path, preexec_fn=_full_disk_at_4_kib)
    assert run.returncode == 2 and run.stdout == ""
    assert "out.csv: cannot write: File too large" in error_line(run, argv[0])
    assert files_in(tmp_path) == set()


# -- Numbers at the boundary -----------------------------------------------------------------


@pytest.mark.parametrize("level", ["inf", "1e300", "1e-300", "nan"])
def test_implausible_noise_levels_are_an_option_error(tmp_path, level):
    run = zerocal(
        "solve", CELL, SAMPLES, "--q-noise", level, "--export-json", "o.json", cwd=tmp_path
    )
    assert run.returncode == 2 and run.stdout == ""
    assert "argument --q-noise" in error_line(run, "solve")
    assert files_in(tmp_path) == set()


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ("normal = [0.0, -0.479, 0.878]", "normal = [1e300, 1e300, 1e300]", "normal has length"),
        ("point = [0.0, -0.45, 0.10]", "point = [1e300, -0.45, 0.10]", "from the robot base"),
    ],
    ids=["huge-normal", "huge-point"],
)
def test_huge_setup_numbers_are_bad_input(tmp_path, old, new, words):
    setup_file(tmp_path, "huge.toml", (old, new))
    run = zerocal("solve", "huge.toml", SAMPLES, *NOISE, cwd=tmp_path)
    assert run.returncode == 2 and "huge.toml:1" in error_line(run, "solve")
    assert words in run.stderr


@pytest.fixture
def urdf_cell(tmp_path):
    """Return a function writing the example cell on a URDF edited by ``edit`` (text -> bytes)."""
    assert (
        zerocal(
            "solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND, "--export-urdf", "arm.urdf", cwd=tmp_path
        ).returncode
        == 0
    )
    base = (tmp_path / "arm.urdf").read_text()

    def write(name: str, edit) -> str:
        (tmp_path / f"{name}.urdf").write_bytes(edit(base))
        setup_file(
            tmp_path,
            f"{name}.toml",
            ('model = "ur5"', f'urdf = "{name}.urdf"\ntip_frame = "tool0"'),
        )
        return f"{name}.toml"

    return write


def test_a_urdf_joint_axis_of_zero_is_bad_input(tmp_path, urdf_cell):
    setup = urdf_cell(
        "zero", lambda t: t.replace('<axis xyz="0 0 1"', '<axis xyz="0 0 0"', 1).encode()
    )
    run = zerocal("solve", setup, SAMPLES, *NOISE, cwd=tmp_path)
    assert run.returncode == 2
    assert "zero.urdf joint 'shoulder_pan_joint': has axis 0 0 0" in error_line(run, "solve")


def test_a_non_utf8_urdf_names_its_file(tmp_path, urdf_cell):
    setup = urdf_cell(
        "latin", lambda t: t.replace("<robot", "<!-- caf\xe9 --><robot", 1).encode("latin-1")
    )
    run = zerocal("solve", setup, SAMPLES, *NOISE, cwd=tmp_path)
    assert run.returncode == 2 and "latin.urdf: not UTF-8 text" in error_line(run, "solve")


@pytest.mark.parametrize("seed", [0, 1])
def test_synth_never_writes_readings_that_solve_refuses(tmp_path, urdf_cell, seed):
    # Joint limits of +-3 rad (elbow +-2.6): hidden offsets of 1 rad and a 0.1
    # rad joint noise push some readings beyond them unless synth keeps them inside.
    def tight(text: str) -> bytes:
        text = text.replace('lower="-6.28318530718" upper="6.28318530718"', 'lower="-3" upper="3"')
        text = text.replace(
            'lower="-3.14159265359" upper="3.14159265359"', 'lower="-2.6" upper="2.6"'
        )
        return text.encode()

    setup = urdf_cell("tight", tight)
    synth = zerocal(
        "synth", setup, "-n", "300", "--true-offsets=1,-1,1,-1,1,-1", "--q-noise", "0.1",
        "--noise", "gauss", "--cone", "60", "--seed", seed, "-o", "x.csv", cwd=tmp_path,
    )  # fmt: skip
    assert synth.returncode == 0, synth.stderr
    q = load_samples(tmp_path / "x.csv", load_setup(tmp_path / setup)).q_read
    limit = np.array([3, 3, 2.6, 3, 3, 3])
    assert np.all(np.abs(q) <= limit)
    run = zerocal("solve", setup, "x.csv", "--json", cwd=tmp_path)
    assert run.returncode in (0, 9), run.stderr  # judged, never refused as bad input


# -- Files as people make them ---------------------------------------------------------------


def test_a_csv_with_a_utf8_bom_is_read(tmp_path):
    (tmp_path / "bom.csv").write_bytes(b"\xef\xbb\xbf" + SAMPLES.read_bytes())
    plain = zerocal("solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND, "--json", cwd=tmp_path)
    bom = zerocal("solve", CELL, "bom.csv", *NOISE, *PAPER_BOUND, "--json", cwd=tmp_path)
    assert plain.returncode == bom.returncode == 0, bom.stderr
    assert _json(bom)["offsets"] == _json(plain)["offsets"]


def test_line_numbers_stay_right_after_a_quoted_multi_line_field(tmp_path):
    header, *rows = SAMPLES.read_text().splitlines()
    two_lines = '"plate0\n",' + rows[1].split(",", 1)[1]  # a name over two lines
    bad = "plate0,abc," + rows[3].split(",", 2)[2]
    (tmp_path / "x.csv").write_text("\n".join([header, rows[0], two_lines, rows[2], bad]) + "\n")
    run = zerocal("solve", CELL, "x.csv", cwd=tmp_path)
    assert run.returncode == 2
    assert "x.csv:6: q1='abc' is not a number" in error_line(run, "solve")


def test_plate_names_are_stripped_alike_in_the_setup_and_the_samples(tmp_path):
    setup_file(tmp_path, "sp.toml", ('name = "plate0"', 'name = " plate0 "'))
    spaced = SAMPLES.read_text().replace("\nplate0,", "\n plate0 ,")
    (tmp_path / "sp.csv").write_text(spaced)
    plain = zerocal("solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND, "--json", cwd=tmp_path)
    assert plain.returncode == 0, plain.stderr
    want = _json(plain)["offsets"]
    for setup, samples in (("sp.toml", SAMPLES), (CELL, "sp.csv"), ("sp.toml", "sp.csv")):
        run = zerocal("solve", setup, samples, *NOISE, *PAPER_BOUND, "--json", cwd=tmp_path)
        assert run.returncode == 0, run.stderr
        assert _json(run)["offsets"] == want


# -- Size and reach --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (("synth", CELL, "-n", "1000001", "-o", "x.csv"), "-n/--count: must be 1 to 1000000"),
        (("plan", CELL, "-n", "1001", "-o", "x.csv"), "-n/--count: must be 1 to 1000"),
        (("plan", CELL, "--pool", "20001", "-o", "x.csv"), "--pool: must be 1 to 20000"),
        (("calibrate", CELL, "-n", "1001"), "-n/--count: must be 1 to 1000"),
        (("probe", CELL, "-n", "1001", "-o", "x.csv"), "-n/--count: must be 1 to 1000"),
    ],
    ids=["synth", "plan-count", "plan-pool", "calibrate", "probe"],
)
def test_a_count_beyond_the_documented_bound_is_refused(tmp_path, argv, option):
    run = zerocal(*argv, cwd=tmp_path)
    assert run.returncode == 2 and f"argument {option}" in run.stderr
    assert files_in(tmp_path) == set()
    bound = option.split(" to ")[1]
    help_text = zerocal(argv[0], "--help", cwd=tmp_path).stdout
    # The bound is documented where it applies (with or without a thousands comma).
    assert f"at most {int(bound):,}" in help_text or f"at most {bound}" in help_text


def _far_plate(tmp_path, y: str):
    return setup_file(
        tmp_path,
        "edge.toml",
        ("point = [0.0, -0.45, 0.10]", f"point = [0.0, -{y}, 0.10]"),
        ("size = [0.30, 0.30]", "size = [0.40, 0.40]"),
    )


def test_plan_skips_unreachable_candidates_and_says_how_many(tmp_path):
    setup = _far_plate(tmp_path, "0.90")  # part of the plate is out of reach
    plan = ("plan", setup, "-n", "10", "--pool", "300", "-o", "p.csv")
    doc = _json(zerocal(*plan, "--json", cwd=tmp_path))
    assert doc["poses"] == 10 and 0 < doc["skipped_candidates"] < 300
    run = zerocal(*plan, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "wrote 10 poses" in run.stdout
    assert (
        f"candidate pool: skipped {doc['skipped_candidates']} of 300 requested poses: plate0"
        in (run.stdout)
    )


def test_probe_random_skips_unreachable_poses_and_says_how_many(tmp_path):
    setup = _far_plate(tmp_path, "0.95")
    run = zerocal("probe", setup, "-n", "20", "--random", "-o", "c.csv", "--json", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    doc = _json(run)
    assert doc["skipped_poses"] > 0 and doc["contacts"] + doc["skipped_poses"] == 20
    text = zerocal("probe", setup, "-n", "20", "--random", "-o", "c.csv", cwd=tmp_path)
    assert f"skipped {doc['skipped_poses']} of 20 requested poses: plate0" in text.stdout


def test_an_unreachable_plate_exits_5_naming_it(tmp_path):
    setup = _far_plate(tmp_path, "3")
    for argv in (("plan", setup, "-n", "8", "--pool", "50", "-o", "x.csv"),
                 ("probe", setup, "-n", "5", "--random", "-o", "x.csv")):  # fmt: skip
        run = zerocal(*argv, cwd=tmp_path)
        assert run.returncode == 5 and "plate 'plate0'" in error_line(run, argv[0])
    assert files_in(tmp_path) == {"edge.toml"}


def test_synth_on_a_mostly_unreachable_plate_says_how_many_it_placed(tmp_path):
    # synth promises exactly -n contacts: when only some can be placed it says
    # how many of how many, and writes nothing.
    setup = _far_plate(tmp_path, "0.95")
    run = zerocal("synth", setup, "-n", "20", "-o", "c.csv", cwd=tmp_path)
    assert run.returncode == 5
    assert re.search(r"only \d+ of 20 synthetic contacts could be placed", error_line(run, "synth"))
    assert files_in(tmp_path) == {"edge.toml"}
