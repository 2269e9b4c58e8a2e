"""``zerocal``'s parser loads none of the commands' heavy dependencies: a command loads its own."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.support.paths import ROOT

HEAVY = (
    "scipy",
    "pinocchio",
    "mujoco",
    "fastapi",
    "asyncua",
    "sqlalchemy",
    "filterpy",
    "cryptography",
)
GUARD_S = 120  # only so a broken build cannot hang the suite; never a speed check
PROBE = f"""
import json, sys
import service.cli.main
service.cli.main.build_parser()
loaded = sorted({{name.partition(".")[0] for name in sys.modules}} & set({HEAVY!r}))
print(json.dumps({{"cli": service.cli.main.__file__, "loaded": loaded}}))
"""


def test_building_the_parser_imports_no_heavy_module():
    # A fresh interpreter: this one has imported everything already. From the
    # checkout's root, so that it is this checkout's service.cli.main that loads.
    ran = subprocess.run(
        [sys.executable, "-c", PROBE],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=GUARD_S,
        check=True,
    )
    seen = json.loads(ran.stdout)
    assert Path(seen["cli"]).resolve() == ROOT / "service" / "cli" / "main.py"
    assert seen["loaded"] == []


def test_the_parsers_model_choices_and_bound_are_the_identifications():
    """options.py keeps them as literals so that building the parser imports no numpy."""
    from calibration.identify.kinematic import MODEL_CHOICES
    from calibration.identify.verdict import MAX_TCP_ERROR_M
    from service.cli import options

    assert options.MODEL_CHOICES == MODEL_CHOICES
    assert options.MAX_TCP_ERROR_M == MAX_TCP_ERROR_M
