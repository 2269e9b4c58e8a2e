"""The interfaces' tables: API tokens, the cell controller's events, the audit log.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-19 22:05:00

New tables only. ``audit_log`` and ``controller_events`` are append-only
(triggers, as 0002's for the version events): the record of who wrote what
through the API or OPC UA is kept by the database itself.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | Sequence[str] | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# (trigger name, table, event, message)
GUARDS = (
    ("audit_log_no_update", "audit_log", "UPDATE", "the audit log is append-only"),
    ("audit_log_no_delete", "audit_log", "DELETE", "the audit log is append-only"),
    ("controller_events_no_update", "controller_events", "UPDATE", "events are append-only"),
    ("controller_events_no_delete", "controller_events", "DELETE", "events are append-only"),
)


def upgrade() -> None:
    op.create_table(
        "api_tokens",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("secret_sha256", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(
            "role IN ('read', 'controller', 'operator')", name=op.f("ck_api_tokens_role")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_api_tokens")),
        sa.UniqueConstraint("name", name=op.f("uq_api_tokens_name")),
        sa.UniqueConstraint("secret_sha256", name=op.f("uq_api_tokens_secret_sha256")),
    )
    op.create_table(
        "controller_events",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("received_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("reported_by", sa.String(length=200), nullable=False),
        sa.Column("detail", sa.JSON(), nullable=False),
        sa.Column("request_run_id", sa.Integer(), nullable=True),
        sa.CheckConstraint(
            "kind IN ('collision', 'protective_stop', 'power_cycle', 'joint_replaced', "
            "'observation')",
            name=op.f("ck_controller_events_kind"),
        ),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_controller_events_robot_id_robots"),
            ondelete="RESTRICT",
        ),
        sa.ForeignKeyConstraint(
            ["request_run_id"],
            ["runs.id"],
            name=op.f("fk_controller_events_request_run_id_runs"),
            ondelete="RESTRICT",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_controller_events")),
    )
    op.create_index(
        "ix_controller_events_robot_id_at", "controller_events", ["robot_id", "at"], unique=False
    )
    op.create_table(
        "audit_log",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("who", sa.String(length=200), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("action", sa.String(length=64), nullable=False),
        sa.Column("robot", sa.String(length=200), nullable=True),
        sa.Column("detail", sa.JSON(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_audit_log")),
    )
    op.create_index("ix_audit_log_at", "audit_log", ["at"], unique=False)
    _guards(create=True)


def _guards(*, create: bool) -> None:
    postgresql = op.get_bind().dialect.name == "postgresql"
    for name, table, event, message in GUARDS:
        if postgresql and create:
            # 23000 integrity_constraint_violation: the driver raises an IntegrityError.
            op.execute(
                f"CREATE FUNCTION {name}() RETURNS trigger LANGUAGE plpgsql AS $$ "
                f"BEGIN RAISE EXCEPTION '{message} ({table})' USING ERRCODE = '23000'; END $$"
            )
            op.execute(
                f"CREATE TRIGGER {name} BEFORE {event} ON {table} "
                f"FOR EACH ROW EXECUTE FUNCTION {name}()"
            )
        elif create:
            op.execute(
                f"CREATE TRIGGER {name} BEFORE {event} ON {table} "
                f"BEGIN SELECT RAISE(ABORT, '{message} ({table})'); END"
            )
        elif postgresql:
            op.execute(f"DROP TRIGGER {name} ON {table}")
            op.execute(f"DROP FUNCTION {name}()")
        else:
            op.execute(f"DROP TRIGGER {name}")


def downgrade() -> None:
    _guards(create=False)
    op.drop_index("ix_audit_log_at", table_name="audit_log")
    op.drop_table("audit_log")
    op.drop_index("ix_controller_events_robot_id_at", table_name="controller_events")
    op.drop_table("controller_events")
    op.drop_table("api_tokens")
