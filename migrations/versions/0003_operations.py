"""What the operations need: robot locks, emulated arms, check poses, check contacts, solve inputs.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15 19:50:00

Columns are added with plain ``ALTER TABLE ... ADD COLUMN`` (SQLite does this
without rebuilding the table), so the triggers of 0002 stay in place. The
contacts' role CHECK gains ``check``: on SQLite that rebuilds ``contacts``
(batch mode), which has no triggers.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | Sequence[str] | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("robots", sa.Column("check_poses", sa.JSON(), nullable=True))
    op.add_column("runs", sa.Column("solve_config", sa.JSON(), nullable=True))
    op.add_column("contacts", sa.Column("residual_m", sa.Float(), nullable=True))
    with op.batch_alter_table("contacts") as batch:
        batch.drop_constraint(op.f("ck_contacts_role"), type_="check")
        batch.create_check_constraint("role", "role IN ('fit', 'held_out', 'check')")
    op.create_table(
        "robot_locks",
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=True),
        sa.Column("holder", sa.String(length=255), nullable=False),
        sa.Column("taken_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("lease_until", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_robot_locks_robot_id_robots"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["run_id"], ["runs.id"], name=op.f("fk_robot_locks_run_id_runs"), ondelete="RESTRICT"
        ),
        sa.PrimaryKeyConstraint("robot_id", name=op.f("pk_robot_locks")),
    )
    op.create_table(
        "emulated_arms",
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("drift", sa.JSON(), nullable=False),
        sa.Column("emulated_time_s", sa.Float(), nullable=False),
        sa.Column("saved_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("sessions", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_emulated_arms_robot_id_robots"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("robot_id", name=op.f("pk_emulated_arms")),
    )


def downgrade() -> None:
    op.drop_table("emulated_arms")
    op.drop_table("robot_locks")
    with op.batch_alter_table("contacts") as batch:
        batch.drop_constraint(op.f("ck_contacts_role"), type_="check")
        batch.create_check_constraint("role", "role IN ('fit', 'held_out')")
        batch.drop_column("residual_m")
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("solve_config")
    with op.batch_alter_table("robots") as batch:
        batch.drop_column("check_poses")
