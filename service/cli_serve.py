"""``zerocal serve``: the daemon beside a cell controller (see :mod:`service.daemon`)."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from pathlib import Path

from service import logs
from service.cli_console import Console
from service.cli_options import database_url_option
from service.commands.robot import open_store, utc_now
from service.config import ServiceConfig
from service.daemon import Daemon


def add_serve_command(command: Callable[..., argparse.ArgumentParser]) -> None:
    """Add ``zerocal serve``."""
    serve = command(
        "serve",
        "run the service: watch every robot's accuracy, calibrate in the plan's idle windows",
        database_url_option(),
    )
    serve.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="the service config (TOML; examples/zerocal.toml)",
    )
    serve.add_argument(
        "--once", action="store_true", help="judge every robot once, run what is due, and exit"
    )


def serve(args: argparse.Namespace, console: Console) -> int:
    """Run ``zerocal serve``: JSON logs on stderr, the decisions of ``--once`` on stdout."""
    config = ServiceConfig.load(args.config)
    logs.configure(config.log_level)
    with open_store(
        args.database_url,
        environ=os.environ,
        config={"store": dict(config.store)},
        clock=utc_now,
        lease_s=config.lease_s,
    ) as store:
        daemon = Daemon(store, config, clock=utc_now)
        if args.once:
            decisions = daemon.tick()
            console.json({"decisions": [d.to_json() for d in decisions]})
            return 0
        daemon.serve()
    return 0
