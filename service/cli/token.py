"""``zerocal token add|list|revoke``: the credentials of the HTTP API and the OPC UA server."""

from __future__ import annotations

import argparse
import os
from typing import TYPE_CHECKING

from service.cli.console import Console
from service.cli.options import AddCommand, database_url_option
from service.store.roles import TokenRole

if TYPE_CHECKING:
    from service.store.tokens import TokenRecord


def add_token_command(command: AddCommand) -> None:
    """Add ``zerocal token``."""
    parser = command(
        "token",
        "manage the API's tokens (also the OPC UA users): add, list, revoke",
        description=(
            "Tokens for the HTTP API (Authorization: Bearer TOKEN) and the OPC UA server "
            "(user NAME, password TOKEN). Roles: read (every GET), controller (plan, "
            "events, observations; and read), operator (force a calibration, activate, "
            "roll back; and read). The store keeps only a token's sha256: it is shown once."
        ),
        handler=token,
    )
    sub = parser.add_subparsers(
        dest="token_command",
        required=True,
        metavar="SUBCOMMAND",
        help="add: a new token, printed once; list: the tokens; revoke: stop one at once",
    )
    db = database_url_option()
    add = sub.add_parser(
        "add",
        parents=[db],
        help="add a token and print it (once)",
        description="Add a token of one role and print it: shown once, the store keeps its hash.",
    )
    add.add_argument("name", help="who uses it: a cell controller's or an operator's name")
    add.add_argument(
        "--role",
        required=True,
        choices=[r.value for r in TokenRole],
        help="read: every GET; controller: plan, events, observations; operator: force, "
        "activate, roll back (both also read)",
    )
    add.add_argument("--json", action="store_true", help='print {"name", "role", "token"}')
    listed = sub.add_parser(
        "list",
        parents=[db],
        help="list the tokens (never their secrets)",
        description="List the tokens: name, role, created, revoked (never their secrets).",
    )
    listed.add_argument("--json", action="store_true", help="print a JSON list")
    revoke = sub.add_parser(
        "revoke",
        parents=[db],
        help="revoke a token: it stops at once",
        description="Revoke a token: the API and OPC UA refuse it from its next request on.",
    )
    revoke.add_argument("name", help="the token's name (as listed)")
    revoke.add_argument("--json", action="store_true", help="print the revoked token as JSON")


def token(args: argparse.Namespace, console: Console) -> bool:
    """Run ``zerocal token SUBCOMMAND``."""
    from service.core.clock import utc_now
    from service.runs.context import open_store
    from service.store import tokens

    with open_store(args.database_url, environ=os.environ, config={}, clock=utc_now) as store:
        with store.sessions.begin() as session:
            if args.token_command == "add":
                record, secret = tokens.add_token(
                    session, args.name, tokens.role_of(args.role), clock=store.clock
                )
                doc: dict[str, object] = {
                    "name": record.name,
                    "role": record.role.value,
                    "token": secret,
                }
                text = (
                    f"token {record.name!r} ({record.role.value}): {secret}\n"
                    "shown once: the store keeps only its hash"
                )
                console.show(args.json, doc, text)
            elif args.token_command == "list":
                records = tokens.tokens(session)
                if args.json:
                    console.json([r.to_json() for r in records])
                else:
                    console.result(_listing(records))
            else:
                record = tokens.revoke(session, args.name, clock=store.clock)
                console.show(
                    args.json,
                    record.to_json(),
                    f"token {record.name!r} revoked at {record.to_json()['revoked_at']}",
                )
    return True


def _listing(records: list[TokenRecord]) -> str:
    if not records:
        return "no tokens: add one with zerocal token add NAME --role ROLE"
    lines = [f"{'name':<24} {'role':<10} {'created':<25} revoked"]
    for r in records:
        revoked = "-" if r.revoked_at is None else r.revoked_at.isoformat(timespec="seconds")
        lines.append(
            f"{r.name:<24} {r.role.value:<10} "
            f"{r.created_at.isoformat(timespec='seconds'):<25} {revoked}"
        )
    return "\n".join(lines)
