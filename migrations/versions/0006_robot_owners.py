"""A fleet of services on one database: which process serves which robot, until when.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15 21:45:00

A new table only (no rebuild: the triggers of 0002 stay in place).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | Sequence[str] | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "robot_owners",
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("owner", sa.String(length=255), nullable=False),
        sa.Column("taken_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("lease_until", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_robot_owners_robot_id_robots"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("robot_id", name=op.f("pk_robot_owners")),
    )


def downgrade() -> None:
    op.drop_table("robot_owners")
