"""A run the service started to serve a request names it: a person's runs stay out of budgets.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-20 07:30:00

``runs.serves_run_id``: the planned run (an operator's or a controller's
request, or the monitor's) that the run served. A robot's cell-time budget
(service/scheduling/budget.py) counts the service's own runs, not the ones a person
asked for. One nullable column; SQLite rebuilds ``runs`` in batch mode (it
has no triggers); runs made before it have none.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | Sequence[str] | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

FK = "fk_runs_serves_run_id_runs"


def upgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("serves_run_id", sa.Integer(), nullable=True))
        batch.create_foreign_key(FK, "runs", ["serves_run_id"], ["id"], ondelete="RESTRICT")


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.drop_constraint(FK, type_="foreignkey")
        batch.drop_column("serves_run_id")
