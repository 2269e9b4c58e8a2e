"""ur-rtde for the UR driver tests: skipped where it is not installed, a failure under CI."""

from __future__ import annotations

import importlib
import os
from types import ModuleType

import pytest


def in_ci() -> bool:
    """Return whether the suite runs under CI (``CI=true``, as CI services set it)."""
    return os.environ.get("CI", "").strip().lower() in ("true", "1")


def require_rtde_receive() -> ModuleType:
    """Return ur-rtde's ``rtde_receive``; skip without it, fail without it under ``CI=true``.

    A silent skip in CI would let the driver's tests stop running unnoticed.
    """
    try:
        return importlib.import_module("rtde_receive")
    except ImportError as exc:
        if in_ci():
            pytest.fail(
                f"CI=true but ur-rtde is not installed ({exc}): pip install -e '.[test,ur]'",
                pytrace=False,
            )
        pytest.skip("ur-rtde is the optional [ur] extra; not installed", allow_module_level=True)
