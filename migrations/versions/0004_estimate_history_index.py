"""The accuracy-estimate history reads from its index: (robot_id, t) covers the errors.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15 20:30:00

A downsampled year of one robot reads half a million estimates; with the
errors in the index, both backends read them from the index alone (an
index-only scan on PostgreSQL, a covering index on SQLite) instead of visiting
each row with its filter state. The new index serves every query the old one
did (same leading columns), so the old one is dropped. Plain CREATE/DROP
INDEX: no table is rebuilt, so the triggers of 0002 stay in place.
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0004"
down_revision: str | Sequence[str] | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_index(
        "ix_accuracy_estimates_robot_id_t_errors",
        "accuracy_estimates",
        ["robot_id", "t", "tcp_error_m", "tcp_error_std_m"],
    )
    op.drop_index("ix_accuracy_estimates_robot_id_t", table_name="accuracy_estimates")


def downgrade() -> None:
    op.create_index("ix_accuracy_estimates_robot_id_t", "accuracy_estimates", ["robot_id", "t"])
    op.drop_index("ix_accuracy_estimates_robot_id_t_errors", table_name="accuracy_estimates")
