"""The layers are enforced: ``make lint``'s import-linter fails on an upward import or a cycle.

Each test copies the product packages and ``pyproject.toml`` (its
``[tool.importlinter]`` contracts) to a temporary folder, adds one import
there, and runs ``lint-imports`` on the copy: the contracts that ``make lint``
checks on the checkout must refuse it, naming the import. The control runs
the same command on the unchanged copy and passes, so a failure is the added
import's and not the copy's.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.paths import ROOT

PACKAGES = ("calibration", "sim", "monitors", "service", "bench")
LINT = Path(sys.executable).parent / "lint-imports"
GUARD_S = 300  # only so a broken build cannot hang the suite; never a speed check


@pytest.fixture(scope="module")
def tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    copy = tmp_path_factory.mktemp("tree")
    for package in PACKAGES:
        shutil.copytree(
            ROOT / package, copy / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    shutil.copy(ROOT / "pyproject.toml", copy / "pyproject.toml")
    return copy


def lint(tree: Path) -> subprocess.CompletedProcess[str]:
    # The copy first on the path, so that grimp reads it and not the installed checkout.
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.run(
        [str(LINT), "--config", "pyproject.toml", "--no-cache", "--no-logo"],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        timeout=GUARD_S,
    )


def with_line(tree: Path, module: str, line: str, tmp_path: Path) -> Path:
    """Return a copy of ``tree`` where ``module`` (a path below it) ends with ``line``."""
    changed = tmp_path / "changed"
    shutil.copytree(tree, changed)
    target = changed / module
    target.write_text(target.read_text(encoding="utf-8") + f"\n{line}\n", encoding="utf-8")
    return changed


def test_the_unchanged_tree_keeps_every_contract(tree: Path) -> None:
    ran = lint(tree)
    assert ran.returncode == 0, ran.stdout + ran.stderr
    assert "0 broken" in ran.stdout


CASES = [
    pytest.param(
        "service/store/engine.py",
        "import service.runs.status",
        "service.store is not allowed to import service.runs",
        id="the store reaching up into the runs",
    ),
    pytest.param(
        "calibration/models/robots.py",
        "import service.core.clock",
        "calibration is not allowed to import service",
        id="the math importing the service",
    ),
    pytest.param(
        # Hidden from a reader of the top of the file.
        "service/scheduling/config.py",
        "def _late():\n    from service.scheduling import policy\n\n    return policy",
        "service.scheduling.config is not allowed to import",
        id="a function-level import closing a cycle in the policy's chain",
    ),
    pytest.param(
        "service/runs/monitor.py",
        "from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    import service.runs.context",
        "No cycles are allowed in service.runs",
        id="a type-checking import closing a cycle between sibling modules",
    ),
]


@pytest.mark.parametrize(("module", "line", "refusal"), CASES)
def test_an_added_import_that_breaks_the_layers_fails_the_lint(
    tree: Path, tmp_path: Path, module: str, line: str, refusal: str
) -> None:
    ran = lint(with_line(tree, module, line, tmp_path))
    assert ran.returncode == 1
    assert refusal in ran.stdout
