"""``zerocal serve``: the daemon beside a cell controller, with its HTTP API and OPC UA server.

Without ``--config`` it runs on the defaults (the API on 127.0.0.1:8470, OPC UA
on 127.0.0.1:4840) and the database of ``ZEROCAL_DATABASE_URL``, so it starts
beside a cell in one line; ``--host``, ``--port`` and ``--opcua-port`` override
the config file's ``[api]`` and ``[opcua]`` tables (see :mod:`service.daemon.serve`).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from calibration.errors import InputError
from service.cli.console import Console
from service.cli.options import AddCommand, database_url_option

if TYPE_CHECKING:
    from service.config.settings import ServiceConfig


def add_serve_command(command: AddCommand) -> None:
    """Add ``zerocal serve``."""
    parser = command(
        "serve",
        "run the service: watch every robot's accuracy, calibrate in the plan's idle windows",
        database_url_option(),
        handler=serve,
    )
    parser.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="the service config (TOML; examples/zerocal.toml)",
    )
    parser.add_argument(
        "--host", metavar="H", help="the address the HTTP API and OPC UA listen on [127.0.0.1]"
    )
    parser.add_argument(
        "--port", type=_port, metavar="P", help="the HTTP API's port (0: any free one) [8470]"
    )
    parser.add_argument(
        "--opcua-port", type=_port, metavar="P", help="the OPC UA server's port [4840]"
    )
    parser.add_argument(
        "--once",
        action="store_true",
        help="judge every robot once, run what is due, and exit (no API, no OPC UA)",
    )


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a port is an integer, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is in [0, 65535], got {port}")
    return port


def overridden(config: ServiceConfig, args: argparse.Namespace) -> ServiceConfig:
    """Return ``config`` with the command line's ``--host``, ``--port``, ``--opcua-port``."""
    api, opcua = config.api, config.opcua
    if args.host is not None:
        api, opcua = replace(api, host=args.host), replace(opcua, host=args.host)
    if args.port is not None:
        api = replace(api, port=args.port)
    if args.opcua_port is not None:
        if args.opcua_port == 0:
            raise InputError("--opcua-port", "OPC UA needs a fixed port (its endpoint URL)")
        opcua = replace(opcua, port=args.opcua_port)
    return replace(config, api=api, opcua=opcua)


def serve(args: argparse.Namespace, console: Console) -> bool:
    """Run ``zerocal serve``: JSON logs on stderr, the decisions of ``--once`` on stdout."""
    from service.config.settings import ServiceConfig
    from service.core import logs
    from service.core.clock import utc_now
    from service.daemon.loop import Daemon
    from service.daemon.serve import Service
    from service.runs.context import open_store

    config = overridden(ServiceConfig.load(args.config), args)
    logs.configure(config.log_level)
    with open_store(
        args.database_url,
        environ=os.environ,
        config={"store": dict(config.store)},
        clock=utc_now,
        lease_s=config.lease_s,
    ) as store:
        if args.once:
            decisions = Daemon(store, config, clock=utc_now).tick()
            console.json({"decisions": [d.to_json() for d in decisions]})
            return True
        Service(store, config, clock=utc_now).run()
    return True
