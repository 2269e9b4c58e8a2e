"""Issue 7's consistent command line, through the ``zerocal`` entry point and its script.

Every command that prints a result: ``--json`` is one JSON object on stdout
and nothing else (nothing on stderr either when it is not a terminal); a
stdout closed before the result is written ends quietly with the usual
status; progress shows on stderr only when stderr is a terminal. Every
command's ``--help`` shows every option's help and default; the exit codes
the commands return are the ones ``zerocal --help`` documents. What only a
process shows (a closed stdout, a pipe to ``head``, a terminal) runs the
installed script; the rest runs in-process (:func:`hostile.zerocal`).
"""

from __future__ import annotations

import argparse
import json
import os
import pty
import re
import subprocess
from pathlib import Path

import pytest

from service.cli.main import build_parser
from tests.support.hostile import CELL, EXE, GUARD_S, NOISE, SAMPLES, files_in, setup_file, zerocal

# The example's contacts are the paper's noisy case: 100 of them predict 0.84-0.86 mm
# over the working volume, above the default bound of 0.5 mm. Here they are only
# valid input: a bound that suits that noise lets the solve succeed.
PAPER_BOUND = ("--max-tcp-error", "0.002")
# Each command that prints a result, with small counts; files go to the run's folder.
JSON_COMMANDS = {
    "solve": ("solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND, "--json"),
    "synth": ("synth", CELL, "-n", "8", "-o", "x.csv", "--json"),
    "plan": ("plan", CELL, "-n", "8", "--pool", "300", "-o", "p.csv", "--json"),
    "probe": ("probe", CELL, "-n", "4", "--random", "-o", "c.csv", "--json"),
    "calibrate": ("calibrate", CELL, "-n", "12", "--random", "--json"),
    "advise": ("advise", CELL, "--json"),
}
# ur-model needs a controller (tests/service/test_ur_primary.py serves one);
# study --quick takes some 12 s: its --json is test_cli_grammar.py's, its
# closed stdout is below.
WRITES = {"synth": {"x.csv"}, "plan": {"p.csv"}, "probe": {"c.csv"}}


def _strict_json(text: str) -> dict:
    def refuse(constant: str) -> None:
        raise AssertionError(f"{constant} is not JSON")

    assert text.endswith("\n") and text.count("\n") == 1, text
    doc = json.loads(text, parse_constant=refuse)
    assert isinstance(doc, dict)
    return doc


@pytest.mark.parametrize("command", sorted(JSON_COMMANDS))
def test_json_is_one_object_on_stdout_and_nothing_else(tmp_path, command):
    run = zerocal(*JSON_COMMANDS[command], cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""  # stderr is a pipe here: no progress bar, no notes
    doc = _strict_json(run.stdout)
    assert doc
    assert files_in(tmp_path) == WRITES.get(command, set())


@pytest.mark.parametrize("command", [*sorted(JSON_COMMANDS), "study"])
def test_a_stdout_closed_before_the_result_ends_quietly(tmp_path, command):
    argv = JSON_COMMANDS.get(command, ("study", "--quick", "--output-dir", "out", "--json"))
    # The reader is gone before zerocal writes: its one write meets a closed pipe.
    with subprocess.Popen(
        [str(EXE), *map(str, argv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    ) as process:
        assert process.stdout is not None and process.stderr is not None
        process.stdout.close()
        err = process.stderr.read()
        assert process.wait(timeout=GUARD_S) == 0
    assert err == ""  # no BrokenPipeError, no traceback


def test_a_pipe_to_head_gets_its_bytes_and_the_usual_status(tmp_path):
    argv = " ".join(f"'{a}'" for a in map(str, JSON_COMMANDS["solve"]))
    shell = subprocess.run(
        ["bash", "-o", "pipefail", "-c", f"'{EXE}' {argv} | head -c 100"],
        capture_output=True,
        text=True,
        timeout=GUARD_S,
        check=False,
        cwd=tmp_path,
    )
    assert shell.returncode == 0 and shell.stderr == ""
    assert len(shell.stdout) == 100 and shell.stdout.startswith('{"offsets": [')


def test_progress_goes_to_stderr_only_when_it_is_a_terminal(tmp_path):
    argv = [str(EXE), "calibrate", str(CELL), "-n", "12", "--random", "--json"]
    master, slave = pty.openpty()
    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=slave, cwd=tmp_path) as process:
        os.close(slave)
        seen = b""
        try:
            while True:
                try:
                    chunk = os.read(master, 4096)
                except OSError:  # the process closed the terminal
                    break
                if not chunk:
                    break
                seen += chunk
        finally:
            os.close(master)
        assert process.stdout is not None
        out = process.stdout.read().decode()
        assert process.wait(timeout=GUARD_S) == 0
    shown = seen.decode().replace("\r\n", "\n")
    assert "calibrate [" in shown and "12/12" in shown  # the bar, to its end
    assert shown.endswith("\n")  # the line was closed
    assert _strict_json(out)["contacts"] == 12  # and the result alone on stdout
    # The same run into a pipe: no bar at all (the JSON test above checks stderr == "").


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    (action,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_help_of_every_command_shows_every_option_its_help_and_default(tmp_path, command):
    run = zerocal(command, "--help", cwd=tmp_path)
    assert run.returncode == 0 and run.stderr == ""
    text = " ".join(run.stdout.split())
    assert "(default: None)" not in text and "(default: False)" not in text
    for action in _subparsers()[command]._actions:
        name = action.option_strings[-1] if action.option_strings else action.metavar
        assert name and str(name) in text, (command, action.dest)
        assert action.help and " ".join(action.help.split()) in text, (command, action.dest)
        if action.option_strings and action.default not in (None, False, argparse.SUPPRESS):
            assert f"(default: {action.default}" in text or "default:" in action.help, (
                command,
                action.dest,
            )


def test_version_and_top_level_help(tmp_path):
    version = zerocal("--version", cwd=tmp_path)
    assert (version.returncode, version.stdout, version.stderr) == (0, "zerocal 0.1.0\n", "")
    top = zerocal("--help", cwd=tmp_path)
    assert top.returncode == 0
    for command in _subparsers():
        assert re.search(rf"^\s+{re.escape(command)}\s", top.stdout, re.M), command


def _documented_codes(tmp_path: Path) -> dict[int, str]:
    text = zerocal("--help", cwd=tmp_path).stdout
    epilog = text[text.index("exit codes:") :]
    return {int(c): m for c, m in re.findall(r"^\s+(\d+)\s+(.+)$", epilog, re.M)}


def test_the_documented_exit_codes_are_0_to_11_and_130(tmp_path):
    assert sorted(_documented_codes(tmp_path)) == [*range(12), 130]


@pytest.mark.parametrize(
    ("case", "code", "meaning"),
    [
        ("ok", 0, "success"),
        ("missing-file", 2, "bad input"),
        ("bad-option", 2, "bad input"),
        ("too-few", 3, "too few contacts"),
        ("unreachable", 5, "unreachable poses"),
        ("no-controller", 7, "robot error"),
        ("untrustworthy", 9, "not trustworthy"),
    ],
)
def test_a_command_returns_the_code_the_help_documents(tmp_path, case, code, meaning):
    # 1 (a bug), 4, 6, 130 and 7 on the arm need an injected fault or a signal:
    # test_cli_exit_codes.py and test_cli_process.py produce them.
    # 8 (driver missing) no command can reach yet: no command drives a UR arm.
    argv: tuple[object, ...]
    if case == "ok":
        argv = ("solve", CELL, SAMPLES, *NOISE, *PAPER_BOUND)
    elif case == "missing-file":
        argv = ("solve", CELL, "missing.csv")
    elif case == "bad-option":
        argv = ("solve", CELL, SAMPLES, "--loss", "square")
    elif case == "too-few":
        assert zerocal("synth", CELL, "-n", "4", "-o", "few.csv", cwd=tmp_path).returncode == 0
        argv = ("solve", CELL, "few.csv")
    elif case == "unreachable":
        far = setup_file(tmp_path, "far.toml", ("[0.0, -0.45, 0.10]", "[0.0, -3.0, 0.10]"))
        argv = ("probe", far, "-n", "3", "--random", "-o", "x.csv")
    elif case == "no-controller":  # nothing listens on port 1: the connection is refused
        argv = ("ur-model", "127.0.0.1", "--port", "1", "--family", "ur5", "-o", "x.urdf")
    else:  # untrustworthy for its prior, not for the paper's noise
        argv = ("solve", CELL, SAMPLES, *PAPER_BOUND, "--prior-offsets", "3,3,3,3,3,3")
    run = zerocal(*argv, cwd=tmp_path)
    assert run.returncode == code, run.stderr
    assert meaning in _documented_codes(tmp_path)[code]
    assert "Traceback" not in run.stderr
    assert not {"x.csv", "x.urdf"} & files_in(tmp_path)
