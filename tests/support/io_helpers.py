"""A two-plate setup text and helpers shared by the setup and samples loader tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from calibration.errors import InputError
from tests.support.paths import ROOT

EXAMPLES = ROOT / "examples"

# Two plates, so that errors in the second [[planes]] entry can be told from
# errors in the first. Every line is unique, so a test can find its number.
SETUP = """\
[robot]
model = "ur5"

[probe]
tcp = [0.03, 0.0, 0.10]
radius = 0.01

[[planes]]
name = "plate0"
point = [0.0, -0.45, 0.10]
normal = [0.0, -0.479, 0.878]
size = [0.30, 0.30]
estimate = false

[[planes]]
name = "plate1"
point = [0.45, 0.0, 0.12]
normal = [0.479, 0.0, 0.878]
size = [0.25, 0.20]
"""


def line_of(text: str, line: str) -> int:
    """Return the 1-based number of the one line of ``text`` equal to ``line``."""
    hits = [i + 1 for i, each in enumerate(text.splitlines()) if each == line]
    assert len(hits) == 1, f"{line!r} occurs {len(hits)} times"
    return hits[0]


def replace_line(text: str, old: str, new: str) -> str:
    lines = text.splitlines()
    assert lines.count(old) == 1, f"{old!r} is not a unique line"
    return "\n".join(new if each == old else each for each in lines) + "\n"


def write(tmp_path: Path, text: str, name: str = "cell.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def check_error(info: pytest.ExceptionInfo, path: Path, fragment: str, line: int | None) -> None:
    """The error names the file, the line (when one is expected) and the problem."""
    error = info.value
    assert isinstance(error, InputError)
    assert error.source == str(path)
    assert fragment in error.problem
    assert error.line == line
    where = str(path) if line is None else f"{path}:{line}"
    assert str(error).startswith(f"{where}: ")
    assert fragment in str(error)
