"""An alert kind for a calibration the gates did not activate: the service stops retrying.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-19 19:30:00

Only the check constraint on ``schedule_alerts.kind`` changes (SQLite:
batch mode rebuilds the table, which has no triggers).
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0007"
down_revision: str | Sequence[str] | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

OLD = "kind IN ('no_window', 'knock', 'overrun')"
NEW = "kind IN ('no_window', 'knock', 'overrun', 'calibration_rejected')"


def _kinds(allowed: str) -> None:
    with op.batch_alter_table("schedule_alerts", schema=None) as batch_op:
        batch_op.drop_constraint(op.f("ck_schedule_alerts_kind"), type_="check")
        batch_op.create_check_constraint("kind", allowed)


def upgrade() -> None:
    _kinds(NEW)


def downgrade() -> None:
    op.execute("DELETE FROM schedule_alerts WHERE kind = 'calibration_rejected'")
    _kinds(OLD)
