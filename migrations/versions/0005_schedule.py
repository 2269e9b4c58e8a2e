"""The scheduler's tables: production plans, their jobs, bookings, alerts.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-15 21:15:54

New tables only (no table is rebuilt, so the triggers of 0002 stay in place).
``planned_jobs`` carries traceability: the offset version active during each
job and the estimated error's upper bound at its start.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | Sequence[str] | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # One table with its indices a step, parents before children.
    _create_production_plans()
    _create_bookings()
    _create_schedule_alerts()
    _create_planned_jobs()


def _create_production_plans() -> None:
    op.create_table(
        "production_plans",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("horizon_start", sa.DateTime(timezone=True), nullable=False),
        sa.Column("horizon_end", sa.DateTime(timezone=True), nullable=False),
        sa.Column("document", sa.JSON(), nullable=False),
        sa.Column("received_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_production_plans_robot_id_robots"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_production_plans")),
    )
    with op.batch_alter_table("production_plans", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_production_plans_robot_id"), ["robot_id"], unique=False
        )


def _create_bookings() -> None:
    op.create_table(
        "bookings",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("window_start", sa.DateTime(timezone=True), nullable=False),
        sa.Column("window_end", sa.DateTime(timezone=True), nullable=False),
        sa.Column("start_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("deadline", sa.DateTime(timezone=True), nullable=False),
        sa.Column("duration_s", sa.Float(), nullable=False),
        sa.Column("before_job", sa.String(length=200), nullable=True),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("request_run_id", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("kind IN ('check', 'calibration')", name=op.f("ck_bookings_kind")),
        sa.CheckConstraint(
            "state IN ('booked', 'started', 'done', 'moved', 'cancelled')",
            name=op.f("ck_bookings_state"),
        ),
        sa.ForeignKeyConstraint(
            ["request_run_id"],
            ["runs.id"],
            name=op.f("fk_bookings_request_run_id_runs"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_bookings_robot_id_robots"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_bookings")),
    )
    with op.batch_alter_table("bookings", schema=None) as batch_op:
        batch_op.create_index("ix_bookings_robot_id_state", ["robot_id", "state"], unique=False)


def _create_schedule_alerts() -> None:
    op.create_table(
        "schedule_alerts",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("reason", sa.Text(), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=True),
        sa.Column("cleared_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(
            "kind IN ('no_window', 'knock', 'overrun')", name=op.f("ck_schedule_alerts_kind")
        ),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_schedule_alerts_robot_id_robots"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["run_id"],
            ["runs.id"],
            name=op.f("fk_schedule_alerts_run_id_runs"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_schedule_alerts")),
    )
    with op.batch_alter_table("schedule_alerts", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_schedule_alerts_robot_id"), ["robot_id"], unique=False)


def _create_planned_jobs() -> None:
    op.create_table(
        "planned_jobs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("plan_id", sa.Integer(), nullable=False),
        sa.Column("job", sa.String(length=200), nullable=False),
        sa.Column("start_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("end_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=True),
        sa.Column("error_bound_m", sa.Float(), nullable=True),
        sa.Column("recorded_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint("end_at > start_at", name=op.f("ck_planned_jobs_interval")),
        sa.ForeignKeyConstraint(
            ["plan_id"],
            ["production_plans.id"],
            name=op.f("fk_planned_jobs_plan_id_production_plans"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_planned_jobs_robot_id_robots"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["version_id"],
            ["offset_versions.id"],
            name=op.f("fk_planned_jobs_version_id_offset_versions"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_planned_jobs")),
    )
    with op.batch_alter_table("planned_jobs", schema=None) as batch_op:
        batch_op.create_index(
            "ix_planned_jobs_robot_id_start_at", ["robot_id", "start_at"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("planned_jobs", schema=None) as batch_op:
        batch_op.drop_index("ix_planned_jobs_robot_id_start_at")

    op.drop_table("planned_jobs")
    with op.batch_alter_table("schedule_alerts", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_schedule_alerts_robot_id"))

    op.drop_table("schedule_alerts")
    with op.batch_alter_table("bookings", schema=None) as batch_op:
        batch_op.drop_index("ix_bookings_robot_id_state")

    op.drop_table("bookings")
    with op.batch_alter_table("production_plans", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_production_plans_robot_id"))

    op.drop_table("production_plans")
