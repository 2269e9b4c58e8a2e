"""The command line of :mod:`bench.autonomy` (its docstring says what each flag does)."""

from __future__ import annotations

import argparse

from service.config.settings import DEFAULT_RISK
from service.scheduling.config import SchedulerConfig

__all__ = ["parser"]


def parser(description: str, policies: tuple[str, ...]) -> argparse.ArgumentParser:
    """Return the bench's argument parser (``policies``: the rows it can run)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--shifts", type=int, default=100)
    parser.add_argument("--first-seed", type=int, default=0, help="the first shift's seed")
    parser.add_argument("--per-robot", type=int, default=10, help="consecutive shifts a robot")
    parser.add_argument("--physics", type=int, default=3, help="shifts run with full physics")
    parser.add_argument(
        "--risk", type=float, default=DEFAULT_RISK, help="the policy's risk (default: service's)"
    )
    parser.add_argument(
        "--policies",
        type=lambda text: [name.strip() for name in text.split(",")],
        default=list(policies),
        help="comma-separated rows to run (default: all of them)",
    )
    parser.add_argument(
        "--check-every-h",
        type=float,
        default=SchedulerConfig().check_every.total_seconds() / 3600.0,
        help="the policy's check_every [h] (default: the service's)",
    )
    parser.add_argument(
        "--check-band",
        type=float,
        default=SchedulerConfig().check_band,
        help="the policy's check_band (default: the service's)",
    )
    parser.add_argument(
        "--budget-risk",
        type=float,
        default=SchedulerConfig().budget_risk,
        help="with a budget: the risk a calibration is due at with an empty bucket "
        "(default: the service's; the risk itself: as before the budget raised it)",
    )
    parser.add_argument(
        "--streams",
        type=int,
        default=1,
        help="run the comparison at each baseline's robot time on this many noise streams",
    )
    parser.add_argument(
        "--exact-time",
        action="store_true",
        help="match each baseline's robot time exactly (at most), not only at most: more runs",
    )
    parser.add_argument(
        "--budget-percent",
        type=float,
        help="give this policy a cell-time budget [%% of job time] (service.scheduling.budget); "
        "without it, the policy also runs with each baseline's robot time as its budget",
    )
    return parser
