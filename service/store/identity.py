"""The identity of a calibration: which model, which setup, which offsets a robot runs.

:func:`identity_hash` plays the part of the UR controller's kinematics
checksum: two robots (or two versions) with the same hash run the same
calibration. :func:`checked_setup_text` reads and checks a setup as given.
"""

from __future__ import annotations

import hashlib
import tomllib
from collections.abc import Sequence
from importlib.metadata import version as package_version
from pathlib import Path

import numpy as np

from calibration.errors import SetupError
from calibration.io.setup import load_setup, parse_setup

# Offsets enter the identity hash rounded to this [rad]: far below any physical
# meaning, far above the last bits a re-solve on another machine may change.
HASH_RESOLUTION_RAD = 1e-12
N_JOINTS = 6


def identity_hash(model: str, setup_sha256: str, offsets: Sequence[float] | np.ndarray) -> str:
    """Return the sha256 (hex) that tells which calibration a robot runs.

    Like the UR controller's kinematics checksum: equal hashes mean the same
    model, the same setup and the same offsets. The hashed text is::

        zerocal identity 1
        model <model: a built-in name, or a URDF's text>
        setup <setup_sha256>
        offsets <o1> <o2> ... <o6>

    each offset [rad] rounded to :data:`HASH_RESOLUTION_RAD` and written as a
    signed integer count of it (so -0.0 and 0.0 agree, and no float formatting
    enters). ``offsets``: shape (6,); anything else is a caller's bug (ValueError).
    """
    values = np.asarray(offsets, dtype=float)
    if values.shape != (N_JOINTS,) or not np.all(np.isfinite(values)):
        raise ValueError(f"identity_hash needs 6 finite offsets, got {values!r}")
    counts = " ".join(str(round(v / HASH_RESOLUTION_RAD)) for v in values)
    canonical = f"zerocal identity 1\nmodel {model}\nsetup {setup_sha256}\noffsets {counts}\n"
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def setup_sha256(setup_text: str) -> str:
    """Return the sha256 (hex) of a setup's text as given (UTF-8)."""
    return hashlib.sha256(setup_text.encode("utf-8")).hexdigest()


def checked_setup_text(setup: Path | str) -> str:
    """Return the setup's text, checked (SetupError naming the file or the text)."""
    if isinstance(setup, Path):
        load_setup(setup)
        return setup.read_text(encoding="utf-8-sig")
    try:
        doc = tomllib.loads(setup)
    except tomllib.TOMLDecodeError as exc:
        raise SetupError("<setup text>", f"not valid TOML: {exc}") from exc
    parse_setup(doc, "<setup text>", setup)
    return setup


def model_identity(setup_text: str) -> str:
    """Return the model part of the identity: the built-in name, or the URDF reference.

    The URDF's own text is not kept in the store, so a URDF robot is named by
    its reference and tip frame (both also inside the setup's hash).
    """
    table = tomllib.loads(setup_text)["robot"]
    if "model" in table:
        return str(table["model"])
    return f"urdf {table['urdf']} tip {table.get('tip_frame', 'tool0')}"


def software_version() -> str:
    """Return the zerocal release that writes a version ("zerocal 0.x.y")."""
    return f"zerocal {package_version('zerocal')}"
