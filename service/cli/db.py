"""``zerocal db upgrade|current``: the store's schema, with the command's options and output.

The work is in :mod:`service.commands.store`, imported when the command runs.
"""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

from service.cli.console import Console
from service.cli.options import AddCommand, Formatter, database_url_option, json_option

if TYPE_CHECKING:
    from service.commands.store import SchemaStatus


def add_db_command(command: AddCommand) -> None:
    """Add ``zerocal db`` and its subcommands."""
    db = command(
        "db",
        "set up the store's database: upgrade its schema, show its revision",
        handler=_db,
    )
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
            parents=[database_url_option(), json_option()],
            formatter_class=Formatter,
        )


def _db(args: argparse.Namespace, console: Console) -> bool:
    from service.commands import store

    # No service config file yet: the option and the environment choose the database.
    do = store.db_upgrade if args.db_command == "upgrade" else store.db_current
    status = do(args.database_url, environ=os.environ, config={})
    console.show(args.json, status.to_json(), format_schema(status))
    return True


def format_schema(status: SchemaStatus) -> str:
    """Return where the database's schema stands, and what an upgrade changed."""
    now = status.revision or "empty (no schema)"
    line = f"{status.url}: revision {now}"
    if status.before != status.revision:
        line += f" (upgraded from {status.before or 'empty'})"
    if status.up_to_date:
        return line + ", up to date"
    return line + f"; this zerocal's revision is {status.head}: run zerocal db upgrade"
