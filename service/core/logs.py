"""Structured logs of the service: one JSON object a line (time, level, robot, run, event).

``log.info("calibration booked", extra={"robot": "cell1", "run": 12, "event": "booked"})``
writes ``{"time": "2026-12-15T10:00:00.000000+00:00", "level": "info",
"event": "booked", "robot": "cell1", "run": 12, "message": "calibration
booked", "logger": "zerocal.daemon"}``. Times are UTC; any other ``extra`` key
that is JSON-ready rides along; an exception adds its type and message.
"""

from __future__ import annotations

import json
import logging
import sys
from datetime import UTC, datetime
from typing import Any, TextIO

# LogRecord's own attributes: everything else on a record came from ``extra``.
_STANDARD = set(vars(logging.makeLogRecord({}))) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """Formats a record as one line of strict JSON."""

    def format(self, record: logging.LogRecord) -> str:
        """Return the record as ``{"time", "level", "event", "robot", "run", "message", ...}``."""
        doc: dict[str, Any] = {
            "time": datetime.fromtimestamp(record.created, UTC).isoformat(),
            "level": record.levelname.lower(),
            "event": getattr(record, "event", None),
            "robot": getattr(record, "robot", None),
            "run": getattr(record, "run", None),
            "message": record.getMessage(),
            "logger": record.name,
        }
        for key, value in vars(record).items():
            if key not in _STANDARD and key not in doc:
                doc[key] = value
        if record.exc_info and record.exc_info[1] is not None:
            error = record.exc_info[1]
            doc["error"] = {"type": type(error).__name__, "message": str(error)}
        return json.dumps(doc, default=str, allow_nan=False)


def configure(level: str = "info", stream: TextIO | None = None) -> logging.Logger:
    """Send the ``zerocal`` loggers to ``stream`` (stderr) as JSON lines; return the root one."""
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonFormatter())
    logger = logging.getLogger("zerocal")
    # APScheduler's own messages (a skipped or missed trigger), uvicorn's (the
    # API's server) and asyncua's (OPC UA) are lines of the same log, at
    # warning and above: one JSON object a line, nothing else.
    others = [logging.getLogger(name) for name in ("apscheduler", "uvicorn", "asyncua")]
    for each, each_level in ((logger, level.upper()), *((o, "WARNING") for o in others)):
        each.handlers.clear()
        each.addHandler(handler)
        each.setLevel(each_level)
        each.propagate = False
    return logger
