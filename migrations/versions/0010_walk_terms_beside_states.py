"""The drift filter's learning window is kept once, beside the states, not in every state.

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-20 09:20:00

A filter state of format 1 held the whole window its walk is learned from
(up to 200 checks, about 50 kB of JSON once full), in every estimate row. A
state of format 2 leaves it out; the checks an update adds to the window go
in that row's new ``walk_terms`` column (NULL for the rows that add none), and
the monitor reads the window back from the newest of those rows through a
partial index. Rows written before keep their format-1 states, which still
load (the window of the newest one is the base of the rows after it).

Plain ADD COLUMN and CREATE INDEX: no table is rebuilt, so the append-only
triggers of 0002 stay in place. The downgrade drops both (SQLite 3.35 or
later drops a column in place); format-2 states then have no window to load
and the monitor of then starts them afresh. Upgraded again, the monitor
finds fewer terms than the states count: it logs so and learns on from
what is left, the learned walk kept.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | Sequence[str] | None = "0009"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

INDEX = "ix_accuracy_estimates_walk_terms"
WHERE = sa.text("walk_terms IS NOT NULL")


def upgrade() -> None:
    op.add_column("accuracy_estimates", sa.Column("walk_terms", sa.JSON(), nullable=True))
    op.create_index(
        INDEX,
        "accuracy_estimates",
        ["robot_id", "t"],
        sqlite_where=WHERE,
        postgresql_where=WHERE,
    )


def downgrade() -> None:
    op.drop_index(INDEX, table_name="accuracy_estimates")
    op.execute("ALTER TABLE accuracy_estimates DROP COLUMN walk_terms")
