"""A wake-up counter: on SQLite, another process's write wakes ``zerocal serve`` within a second.

Revision ID: 0011
Revises: 0010
Create Date: 2026-12-20 09:40:00

PostgreSQL wakes the serving processes with NOTIFY (service/store/wake.py);
SQLite has nothing like it, so until now a plan stored or a calibration
forced by the CLI (another process) waited for the daemon's interval tick
(60 s by default). Every write that announces itself now bumps the one row
of ``store_wake`` in its own transaction on SQLite, and the daemon polls it
each second. The table is made on both backends (one schema); PostgreSQL
leaves it at 0.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0011"
down_revision: str | Sequence[str] | None = "0010"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    table = op.create_table(
        "store_wake",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("counter", sa.BigInteger(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_store_wake")),
    )
    op.bulk_insert(table, [{"id": 1, "counter": 0}])


def downgrade() -> None:
    op.drop_table("store_wake")
