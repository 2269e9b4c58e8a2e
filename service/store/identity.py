"""The identity of a calibration: which model, which setup, which kinematics a robot runs.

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
from calibration.models.kinematic_model import KinematicModel

# Offsets and frame errors enter the identity hash rounded to this [rad, m]:
# far below any physical meaning, far above the last bits a re-solve on
# another machine may change.
HASH_RESOLUTION_RAD = 1e-12
# Compliance, covariance and prior span many decades: they enter with this
# many significant digits instead.
HASH_DIGITS = 12
N_JOINTS = 6


def identity_hash(
    model: str, setup_sha256: str, kinematics: Sequence[float] | np.ndarray | KinematicModel
) -> str:
    """Return the sha256 (hex) that tells which calibration a robot runs.

    Like the UR controller's kinematics checksum: equal hashes mean the same
    model, the same setup and the same calibrated kinematics. ``kinematics``
    is a :class:`KinematicModel` or the offsets alone, shape (6,) [rad].
    Offsets alone, or a model at level ``offsets``, hash as they always have
    (the covariance does not enter)::

        zerocal identity 1
        model <model: a built-in name, or a URDF's text>
        setup <setup_sha256>
        offsets <o1> <o2> ... <o6>

    each offset [rad] rounded to :data:`HASH_RESOLUTION_RAD` and written as a
    signed integer count of it (so -0.0 and 0.0 agree, and no float formatting
    enters). A model at any other level hashes all of it::

        zerocal identity 2
        model <model>
        setup <setup_sha256>
        level <level>
        offsets <6 counts>
        frame_errors <42 counts, row-major>
        compliance <6 numbers>
        covariance <54 x 54 numbers, row-major, "nan" where unknown> (or "none")
        prior_std <54 numbers>

    the counts as above (of 1e-12 m or rad), the numbers in exponent form
    with :data:`HASH_DIGITS` significant digits (``-0.0`` written as ``0.0``).
    Offsets of another shape or not finite are a caller's bug (ValueError).
    """
    if isinstance(kinematics, KinematicModel) and kinematics.level != "offsets":
        return _model_hash(model, setup_sha256, kinematics)
    offsets = kinematics.offsets if isinstance(kinematics, KinematicModel) else kinematics
    values = np.asarray(offsets, dtype=float)
    if values.shape != (N_JOINTS,) or not np.all(np.isfinite(values)):
        raise ValueError(f"identity_hash needs 6 finite offsets, got {values!r}")
    canonical = (
        f"zerocal identity 1\nmodel {model}\nsetup {setup_sha256}\noffsets {_counts(values)}\n"
    )
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def _model_hash(model: str, setup_sha256: str, kinematics: KinematicModel) -> str:
    """Return the identity hash (format 2) of a model beyond the offsets."""
    covariance = (
        "none" if kinematics.covariance is None else _numbers(kinematics.covariance.ravel())
    )
    prior = "none" if kinematics.prior_std is None else _numbers(kinematics.prior_std)
    canonical = (
        f"zerocal identity 2\nmodel {model}\nsetup {setup_sha256}\n"
        f"level {kinematics.level}\n"
        f"offsets {_counts(kinematics.offsets)}\n"
        f"frame_errors {_counts(kinematics.frame_errors.ravel())}\n"
        f"compliance {_numbers(kinematics.compliance)}\n"
        f"covariance {covariance}\n"
        f"prior_std {prior}\n"
    )
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def _counts(values: np.ndarray) -> str:
    """Return finite ``values`` as signed integer counts of :data:`HASH_RESOLUTION_RAD`."""
    return " ".join(str(round(v / HASH_RESOLUTION_RAD)) for v in values)


def _numbers(values: np.ndarray) -> str:
    """Return ``values`` with :data:`HASH_DIGITS` significant digits; NaN as ``nan``."""
    return " ".join(
        "nan" if np.isnan(v) else format(v + 0.0, f".{HASH_DIGITS - 1}e") for v in values
    )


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
