"""A candidate offset version stored the way a calibration would, for the interface tests."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from datetime import datetime

import numpy as np
from sqlalchemy.orm import Session

from service.store import registry
from service.store.registry import VersionRecord


def candidate(
    session: Session,
    robot: str,
    offsets: Sequence[float],
    clock: Callable[[], datetime],
    *,
    covariance: np.ndarray | None = None,
    verdict: dict | None = None,
) -> VersionRecord:
    """Store the next version of ``robot`` as a candidate (by "test"); return it."""
    return registry.add_candidate(
        session,
        robot,
        offsets=list(offsets),
        covariance=covariance,
        observability=None,
        verdict=verdict,
        residuals=None,
        run_id=None,
        software_version="test",
        who="test",
        clock=clock,
    )
