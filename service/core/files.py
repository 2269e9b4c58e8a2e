"""Reading a user's TOML or JSON file, or an error that names the file and what is wrong.

A byte order mark left by an editor is dropped. The error is an
:class:`~calibration.errors.InputError` (or the subclass the caller names), so
the command line and the API answer it as bad input, never as a crash.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from calibration.errors import InputError


def read_toml(path: Path, *, error: type[InputError] = InputError) -> dict[str, Any]:
    """Return the TOML document in ``path``, or raise ``error`` naming the file."""
    text = _text(path, "", error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(path, f"not valid TOML: {exc}") from exc


def read_json(path: Path, *, what: str = "", error: type[InputError] = InputError) -> Any:
    """Return the JSON document in ``path``, or raise ``error`` naming the file (and ``what``)."""
    text = _text(path, what, error)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(path, f"not JSON: {exc.msg} at line {exc.lineno}") from exc


def _text(path: Path, what: str, error: type[InputError]) -> str:
    """Return the file's text, or raise ``error``: unreadable, or not UTF-8."""
    try:
        return path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        named = f" {what}" if what else ""
        raise error(path, f"cannot read{named}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise error(path, f"not UTF-8 text: {exc.reason} at byte {exc.start}") from exc
