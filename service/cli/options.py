"""The options several command groups share: checked number types, and parent parsers.

Options that several commands share (the setup, the seed, the output file,
``--json``, the hidden offsets, the database URL) are parent parsers, so they
have one name, one help text and one check everywhere; a group's own options
live in its module (:mod:`service.cli.files`, :mod:`service.cli.cell`, ...).
Numbers are checked here, at the option, so a bad value is an argparse error
(exit 2) naming the option.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from calibration.identify.bounds import MAX_CONTACTS, MAX_POOL

if TYPE_CHECKING:
    import numpy as np

# Documented bounds on counts: beyond them a command would run for hours or
# exhaust memory rather than fail with a message. The design's bounds live in
# calibration.identify.bounds (MAX_CONTACTS, MAX_POOL, with the reasons); they hold for
# probe and calibrate too, whose poses come from the design or a file. synth
# streams its output, so its bound is one of time, not of memory.
MAX_SYNTH_CONTACTS = 1_000_000
MAX_PLAN_POOL = MAX_POOL
MAX_CELL_CONTACTS = MAX_CONTACTS
MAX_TIMEOUT_S = 600.0
MAX_CONE_DEG = 79.9  # calibration.design.sampler refuses a cone of 80 deg or more

# What a command group's ``add_..._command`` is given: ``command(name, summary,
# *parents, handler=..., **add_parser_options)`` adds the command's subparser
# (service.cli.main.build_parser) and returns it for the command's own options.
AddCommand = Callable[..., argparse.ArgumentParser]


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def in_range(low: float, high: float, unit: str, *, zero: bool = False) -> Callable[[str], float]:
    """Return an argparse type: a finite number in [low, high] (or exactly 0 if ``zero``)."""

    def parse(text: str) -> float:
        value = _finite(text)
        if zero and value == 0:
            return 0.0
        if not low <= value <= high:
            allowed = f"{low:g} to {high:g} {unit}" + (" (or 0)" if zero else "")
            raise argparse.ArgumentTypeError(f"{text} is outside the plausible range {allowed}")
        return value

    return parse


def count(high: int, *, low: int = 1) -> Callable[[str], int]:
    """Return an argparse type: an integer in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from exc
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be {low} to {high}, got {value}")
        return value

    return parse


def six_offsets(text: str) -> np.ndarray:
    """Return six comma-separated offsets [rad] (an argparse type)."""
    import numpy as np

    try:
        values = np.array([float(v) for v in text.replace(" ", "").split(",")])
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from exc
    if values.shape != (6,) or not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(f"need 6 comma-separated finite numbers, got {text!r}")
    if np.any(np.abs(values) > np.pi):
        raise argparse.ArgumentTypeError(f"offsets are radians within +-pi, got {text!r}")
    return values


class Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Shows defaults, except where there is none (None, a flag's False)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.default is None or action.default is False:
            return action.help or ""
        return super()._get_help_string(action) or ""


def parent() -> argparse.ArgumentParser:
    """Return an empty parent parser (no ``-h`` of its own) for a group of options."""
    return argparse.ArgumentParser(add_help=False)


def setup_option() -> argparse.ArgumentParser:
    """Return the parent parser of the positional ``SETUP``: the cell setup (TOML)."""
    options = parent()
    options.add_argument("setup", type=Path, metavar="SETUP", help="cell setup (TOML)")
    return options


def seed_option(default: int) -> argparse.ArgumentParser:
    """Return the parent parser of ``--seed``."""
    options = parent()
    options.add_argument(
        "--seed",
        type=count(2**63 - 1, low=0),
        default=default,
        help="random seed (the same seed gives the same result)",
    )
    return options


# calibration.identify.kinematic.MODEL_CHOICES and verdict.MAX_TCP_ERROR_M, here
# without importing numpy at start-up (tests/service/cli/test_cli_startup.py
# checks that they agree).
MODEL_CHOICES = ("auto", "offsets", "lengths", "geometric")
MAX_TCP_ERROR_M = 5e-4


def model_option() -> argparse.ArgumentParser:
    """Return the parent parser of ``--model``: the kinematic model level to identify."""
    options = parent()
    options.add_argument(
        "--model",
        choices=MODEL_CHOICES,
        default="auto",
        help="what to identify: the joint offsets, the offsets and the link lengths, or the "
        "whole geometric model (offsets and every fixed placement, a stated prior holding "
        "what the contacts cannot see); auto takes the level that best predicts contacts "
        "it did not see",
    )
    options.add_argument(
        "--max-tcp-error",
        type=in_range(1e-6, 0.1, "m"),
        default=MAX_TCP_ERROR_M,
        metavar="M",
        help="the predicted TCP error RMS over the working volume [m] above which the verdict "
        "says the contacts do not cover the workspace",
    )
    return options


def json_option() -> argparse.ArgumentParser:
    """Return the parent parser of ``--json``: one JSON object on stdout."""
    options = parent()
    options.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout and nothing else"
    )
    return options


def output_option(what: str) -> argparse.ArgumentParser:
    """Return the parent parser of the required ``-o FILE``, the ``what`` to write."""
    options = parent()
    options.add_argument(
        "-o", "--output", type=Path, required=True, metavar="FILE", help=f"{what} to write"
    )
    return options


def true_offsets_option(default: str, what: str) -> argparse.ArgumentParser:
    """Return the parent parser of ``--true-offsets``: ``what``, six offsets [rad]."""
    options = parent()
    options.add_argument(
        "--true-offsets",
        type=six_offsets,
        default=default,
        metavar="O1,...,O6",
        help=f"{what} [rad]",
    )
    return options


def database_url_option() -> argparse.ArgumentParser:
    """Return the parent parser of ``--database-url`` (every store command takes it)."""
    options = parent()
    options.add_argument(
        "--database-url",
        metavar="URL",
        help="the store: sqlite:///FILE or postgresql+psycopg://USER@HOST/DB (default: "
        "environment ZEROCAL_DATABASE_URL, else [store] url of the service config, "
        "else sqlite:///zerocal.db in the working folder)",
    )
    return options
