"""A version carries the robot's whole kinematic model, not only its joint offsets.

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-21 10:00:00

``offset_versions`` gains the model's level (``offsets``, ``lengths``,
``geometric``, ``elastic``; NOT NULL, server default ``offsets``, CHECKed) and
four nullable JSON columns: ``frame_errors`` (7x6, m and rad), ``compliance``
(6, rad/(N m)), ``model_covariance`` (54x54 over the model's parameters) and
``prior_std`` (54). Every version written before is a level-``offsets`` model
with these NULL, so it reads as it did and its identity hash (computed from
its offsets alone at that level) is unchanged; nothing is rewritten.

Plain ADD COLUMN on both backends (SQLite takes the CHECK on the column
itself), so no table is rebuilt and the append-only triggers of 0002 stay.
The immutability trigger is made again to cover the new columns: a version
is immutable but for its state, its whole model included. The downgrade
puts the old trigger back and drops the columns (what a newer version held
beyond its offsets is lost; the offsets stay).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0012"
down_revision: str | Sequence[str] | None = "0011"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TABLE = "offset_versions"
TRIGGER = "offset_versions_immutable"
MESSAGE = "an offset version is immutable but for its state"
LEVELS = ("offsets", "lengths", "geometric", "elastic")
CHECK = f"level IN ({', '.join(repr(v) for v in LEVELS)})"
JSON_COLUMNS = ("frame_errors", "compliance", "model_covariance", "prior_std")
# Every column of offset_versions but state (and the id, never written), as of 0002.
FROZEN_0002 = (
    "robot_id, version, offsets, covariance, observability, verdict, residuals, run_id, "
    "software_version, setup_sha256, identity_sha256, created_at"
)
FROZEN = f"{FROZEN_0002}, level, {', '.join(JSON_COLUMNS)}"


def _guard(columns: str) -> None:
    """Make the immutability trigger again over ``columns`` (its function stays on PostgreSQL)."""
    if op.get_bind().dialect.name == "postgresql":
        op.execute(f"DROP TRIGGER {TRIGGER} ON {TABLE}")
        op.execute(
            f"CREATE TRIGGER {TRIGGER} BEFORE UPDATE OF {columns} ON {TABLE} "
            f"FOR EACH ROW EXECUTE FUNCTION {TRIGGER}()"
        )
    else:
        op.execute(f"DROP TRIGGER {TRIGGER}")
        op.execute(
            f"CREATE TRIGGER {TRIGGER} BEFORE UPDATE OF {columns} ON {TABLE} "
            f"BEGIN SELECT RAISE(ABORT, '{MESSAGE} ({TABLE})'); END"
        )


def upgrade() -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.add_column(
            TABLE,
            sa.Column("level", sa.String(16), server_default="offsets", nullable=False),
        )
        op.create_check_constraint(op.f(f"ck_{TABLE}_level"), TABLE, CHECK)
    else:
        # SQLite adds a table CHECK only by rebuilding the table (which would drop
        # the triggers and, with foreign keys, cascade); a column CHECK it adds in place.
        op.execute(
            f"ALTER TABLE {TABLE} ADD COLUMN level VARCHAR(16) DEFAULT 'offsets' NOT NULL "
            f"CONSTRAINT ck_{TABLE}_level CHECK ({CHECK})"
        )
    for name in JSON_COLUMNS:
        op.add_column(TABLE, sa.Column(name, sa.JSON(), nullable=True))
    _guard(FROZEN)


def downgrade() -> None:
    _guard(FROZEN_0002)
    for name in reversed(JSON_COLUMNS):
        op.execute(f"ALTER TABLE {TABLE} DROP COLUMN {name}")
    if op.get_bind().dialect.name == "postgresql":
        op.drop_constraint(op.f(f"ck_{TABLE}_level"), TABLE, type_="check")
    op.execute(f"ALTER TABLE {TABLE} DROP COLUMN level")
