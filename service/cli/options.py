"""The ``zerocal`` command grammar: one subparser per command, built from shared option groups.

Options that several commands share (the setup, the noise model, the seed,
the output file, ``--json``, the cell) are parent parsers, so they have one
name, one help text and one check everywhere. Numbers are checked here, at
the option, so a bad value is an argparse error (exit 2) naming the option.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from calibration.identify.bounds import MAX_CONTACTS, MAX_POOL, P_STD_RANGE_M, Q_STD_RANGE_RAD
from calibration.models.ur_dh import BUILTIN_MODELS
from service.commands.cell_defaults import TRUE_OFFSETS_RAD
from service.drivers.ur_primary_defaults import DEFAULT_TIMEOUT_S, PRIMARY_PORT

if TYPE_CHECKING:
    import numpy as np

# Noise levels outside the noise model's plausible range are typing slips, not
# noise (calibration.identify.bounds says why); checked here too so that the message
# names the option. synth alone also takes 0: exact data.
Q_NOISE_RANGE = Q_STD_RANGE_RAD
P_NOISE_RANGE = P_STD_RANGE_M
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
PAPER_NOISE = ("0.0005", "0.001")  # Lind (2012): +-0.0005 rad, +-0.001 m, uniform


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


def _parent() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(add_help=False)


def _setup() -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument("setup", type=Path, metavar="SETUP", help="cell setup (TOML)")
    return parent


def _noise(
    q_default: str | None, p_default: str | None, *, zero: bool = False, note: str = ""
) -> argparse.ArgumentParser:
    parent = _parent()
    group = parent.add_argument_group("noise model" + (f" ({note})" if note else ""))
    group.add_argument(
        "--q-noise",
        type=in_range(*Q_NOISE_RANGE, "rad", zero=zero),
        default=q_default,
        metavar="RAD",
        help="joint-reading noise [rad]",
    )
    group.add_argument(
        "--p-noise",
        type=in_range(*P_NOISE_RANGE, "m", zero=zero),
        default=p_default,
        metavar="M",
        help="contact-height noise [m]",
    )
    group.add_argument(
        "--noise",
        choices=("uniform", "gauss"),
        default="uniform",
        help="the levels are half-widths of a uniform noise, or standard deviations",
    )
    return parent


def _seed(default: int) -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument(
        "--seed",
        type=count(2**63 - 1, low=0),
        default=default,
        help="random seed (the same seed gives the same result)",
    )
    return parent


def _json() -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout and nothing else"
    )
    return parent


def _output(what: str) -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument(
        "-o", "--output", type=Path, required=True, metavar="FILE", help=f"{what} to write"
    )
    return parent


def _true_offsets(default: str, what: str) -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument(
        "--true-offsets",
        type=six_offsets,
        default=default,
        metavar="O1,...,O6",
        help=f"{what} [rad]",
    )
    return parent


def _cell(default_count: int) -> argparse.ArgumentParser:
    parent = _parent()
    parent.add_argument(
        "--cell",
        choices=("sim",),
        default="sim",
        help="the cell to drive: sim is the MuJoCo emulated cell (a real UR arm is driven "
        "through the service's UR driver, not from this command)",
    )
    parent.add_argument(
        "-n",
        "--count",
        type=count(MAX_CELL_CONTACTS),
        default=default_count,
        help=f"number of contact poses (at most {MAX_CELL_CONTACTS})",
    )
    choice = parent.add_mutually_exclusive_group()
    choice.add_argument(
        "--poses", type=Path, metavar="FILE", help="poses from zerocal plan (default: design them)"
    )
    choice.add_argument(
        "--random", action="store_true", help="random poses instead of designed ones"
    )
    return parent


def _offsets_text(values: Sequence[float]) -> str:
    return ",".join(f"{v:g}" for v in values)


def add_commands(
    parser: argparse.ArgumentParser,
    handlers: dict[str, Callable[..., Any]],
    extras: Sequence[Callable[[Callable[..., argparse.ArgumentParser]], None]] = (),
) -> None:
    """Add every command's subparser to ``parser``, each set to its handler in ``handlers``.

    ``extras`` add command groups defined in their own modules (``zerocal robot``).
    """
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(
        name: str, summary: str, *parents: argparse.ArgumentParser, **kw: Any
    ) -> argparse.ArgumentParser:
        cmd = sub.add_parser(
            name,
            help=summary,
            description=kw.pop("description", summary[0].upper() + summary[1:] + "."),
            parents=list(parents),
            formatter_class=Formatter,
            **kw,
        )
        cmd.set_defaults(func=handlers[name])
        return cmd

    _solve(command)
    _synth(command)
    _plan(command)
    true = _true_offsets(_offsets_text(TRUE_OFFSETS_RAD), "the emulated arm's hidden offsets")
    command(
        "probe",
        "probe the cell and write the contacts",
        _setup(),
        _cell(30),
        true,
        _seed(0),
        _output("contacts CSV"),
        _json(),
    )
    command(
        "calibrate",
        "plan, probe and solve on the cell end to end",
        _setup(),
        _cell(40),
        true,
        _seed(0),
        _json(),
    )
    _study(command)
    command(
        "advise",
        "say what a setup can identify, how well, and what would help",
        _setup(),
        _noise(*PAPER_NOISE, note="default: the paper's +-0.0005 rad, +-0.001 m uniform"),
        _seed(0),
        _json(),
    )
    _ur_model(command)
    _db(command)
    for extra in extras:
        extra(command)


def database_url_option() -> argparse.ArgumentParser:
    """Return the parent parser of ``--database-url`` (every store command takes it)."""
    parent = _parent()
    parent.add_argument(
        "--database-url",
        metavar="URL",
        help="the store: sqlite:///FILE or postgresql+psycopg://USER@HOST/DB (default: "
        "environment ZEROCAL_DATABASE_URL, else [store] url of the service config, "
        "else sqlite:///zerocal.db in the working folder)",
    )
    return parent


def _db(command: Callable[..., argparse.ArgumentParser]) -> None:
    db = command("db", "set up the store's database: upgrade its schema, show its revision")
    sub = db.add_subparsers(
        dest="db_command",
        required=True,
        metavar="SUBCOMMAND",
        help="upgrade: migrate the schema to this zerocal's revision; current: show the revision",
    )
    for name, summary in (
        ("upgrade", "migrate the database's schema to this zerocal's revision (a no-op if there)"),
        ("current", "show the database's schema revision and whether it is up to date"),
    ):
        sub.add_parser(
            name,
            help=summary,
            description=summary[0].upper() + summary[1:] + ".",
            parents=[database_url_option(), _json()],
            formatter_class=Formatter,
        )


def _solve(command: Callable[..., argparse.ArgumentParser]) -> None:
    solve = command(
        "solve",
        "identify joint offsets from contact samples",
        _setup(),
        _noise(None, None, note="default: none, the scale is estimated from the residuals"),
        _json(),
    )
    solve.add_argument("samples", type=Path, metavar="SAMPLES", help="contact samples (CSV)")
    solve.add_argument(
        "--prior-offsets",
        type=six_offsets,
        metavar="O1,...,O6",
        help="start value, and value kept for unidentifiable offsets [rad] (default: 0)",
    )
    solve.add_argument(
        "--loss",
        choices=("cauchy", "huber", "linear"),
        default="cauchy",
        help="robust loss against outliers (linear: plain least squares)",
    )
    solve.add_argument("--export-urdf", type=Path, metavar="FILE", help="write the calibrated URDF")
    solve.add_argument("--export-json", type=Path, metavar="FILE", help="write the offsets JSON")
    solve.add_argument(
        "--export-anyway",
        action="store_true",
        help="export even a result whose verdict is not ok (the exit code is still 9)",
    )


def _synth(command: Callable[..., argparse.ArgumentParser]) -> None:
    synth = command(
        "synth",
        "write synthetic contacts with known offsets",
        _setup(),
        _true_offsets("0,0,0,0,0,0", "the offsets the contacts are made with"),
        _noise("0", "0", zero=True, note="default: exact data"),
        _seed(0),
        _output("samples CSV"),
        _json(),
    )
    synth.add_argument(
        "-n",
        "--count",
        type=count(MAX_SYNTH_CONTACTS),
        default=100,
        help=f"number of contacts (at most {MAX_SYNTH_CONTACTS:,})",
    )
    synth.add_argument(
        "--cone",
        # The sampler's own range, [0, 80) deg: wider tilts leave no stand-off.
        type=in_range(0.1, MAX_CONE_DEG, "deg"),
        default=25.0,
        metavar="DEG",
        help="largest tilt of the tool axis from the plate normal [deg]",
    )


def _plan(command: Callable[..., argparse.ArgumentParser]) -> None:
    plan = command(
        "plan",
        "choose contact poses by optimal experiment design",
        _setup(),
        _noise(*PAPER_NOISE, note="default: the paper's +-0.0005 rad, +-0.001 m uniform"),
        _seed(0),
        _output("poses CSV"),
        _json(),
    )
    plan.add_argument(
        "-n",
        "--count",
        type=count(MAX_CELL_CONTACTS),
        default=30,
        help=f"number of contact poses (at most {MAX_CELL_CONTACTS:,})",
    )
    plan.add_argument(
        "--criterion",
        choices=("A", "D", "E"),
        default="A",
        help="A: mean squared error, D: determinant, E: smallest singular value",
    )
    plan.add_argument(
        "--pool",
        type=count(MAX_PLAN_POOL),
        default=5000,
        help=f"random candidate poses to choose from (at most {MAX_PLAN_POOL:,})",
    )
    plan.add_argument(
        "--budget-s",
        type=in_range(1.0, 1e6, "s"),
        metavar="S",
        help="cell time the run may take [s]; --count is then the most poses",
    )


def _study(command: Callable[..., argparse.ArgumentParser]) -> None:
    study = command(
        "study",
        "reproduce the paper's Table 1 and Figure 2 on the emulated cell",
        _seed(2012),
        _json(),
    )
    study.add_argument(
        "setup",
        type=Path,
        nargs="?",
        metavar="SETUP",
        help="cell setup (TOML); default: the paper's cell (examples/cell.toml)",
    )
    study.add_argument(
        "--output-dir",
        type=Path,
        default=Path("out/study"),
        metavar="DIR",
        help="folder for the runs CSV and the figures",
    )
    study.add_argument("--quick", action="store_true", help="a small grid (a minute, for tests)")


def _ur_model(command: Callable[..., argparse.ArgumentParser]) -> None:
    ur_model = command(
        "ur-model",
        "write a UR controller's own calibrated kinematics as a URDF",
        _output("URDF"),
        _json(),
    )
    ur_model.add_argument("host", metavar="HOST", help="controller address (primary interface)")
    ur_model.add_argument(
        "--family",
        required=True,
        choices=BUILTIN_MODELS,
        help="the arm's model: joint limits, names, and the nominal the kinematics are checked on",
    )
    ur_model.add_argument(
        "--port", type=count(65535), default=PRIMARY_PORT, help="primary interface TCP port"
    )
    ur_model.add_argument(
        "--timeout",
        type=in_range(0.01, MAX_TIMEOUT_S, "s"),
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help="deadline for the whole read [s]",
    )
