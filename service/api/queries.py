"""The reads only the interfaces make: a run's contacts, the run counts of the metrics.

Plain selects on the store's tables in the caller's session, returned as
JSON-ready dicts and plain tuples.
"""

from __future__ import annotations

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.store.models import Contact, RobotRow, Run


def run_contacts(session: Session, run_id: int) -> list[dict[str, object]]:
    """Return run ``run_id``'s contacts in the order they were made (q [rad], wrench [N, N m])."""
    rows = session.scalars(
        select(Contact).where(Contact.run_id == run_id).order_by(Contact.index_in_run)
    )
    out: list[dict[str, object]] = []
    for c in rows:
        wrench = [c.fx, c.fy, c.fz, c.tx, c.ty, c.tz]
        out.append(
            {
                "index": c.index_in_run,
                "plate": c.plate,
                "role": c.role,
                "q_rad": [c.q1, c.q2, c.q3, c.q4, c.q5, c.q6],
                "wrench": None if all(v is None for v in wrench) else wrench,
                "robot_time": c.robot_time,
                "residual_m": c.residual_m,
            }
        )
    return out


def run_counts(session: Session) -> dict[tuple[str, str, str], int]:
    """Return how many runs each robot has made, by (robot, kind, state).

    Only runs that started: a request (a ``planned`` run, ``succeeded`` once
    another run served it) is not a run of the cell.
    """
    query = (
        select(RobotRow.name, Run.kind, Run.state, func.count(Run.id))
        .join(RobotRow, RobotRow.id == Run.robot_id)
        .where(Run.started_at.is_not(None))
        .group_by(RobotRow.name, Run.kind, Run.state)
    )
    return {(name, kind, state): int(n) for name, kind, state, n in session.execute(query)}
