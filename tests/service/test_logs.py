"""The service's structured logs: one strict JSON object a line."""

from __future__ import annotations

import io
import json
import logging

from service.logs import configure


def test_a_record_is_one_json_line_with_robot_run_and_event():
    out = io.StringIO()
    configure("info", out)
    log = logging.getLogger("zerocal.daemon")
    log.info(
        "calibration booked",
        extra={"robot": "cell1", "run": 12, "event": "booked", "window_s": 900},
    )
    log.debug("not shown at info")
    try:
        raise RuntimeError("arm stopped")
    except RuntimeError:
        log.exception("run failed", extra={"robot": "cell1", "event": "failed"})
    lines = out.getvalue().splitlines()
    assert len(lines) == 2
    first, second = (json.loads(line) for line in lines)
    assert first["time"].endswith("+00:00") and first["level"] == "info"
    assert (first["robot"], first["run"], first["event"]) == ("cell1", 12, "booked")
    assert first["message"] == "calibration booked" and first["window_s"] == 900
    assert second["level"] == "error" and second["run"] is None
    assert second["error"] == {"type": "RuntimeError", "message": "arm stopped"}
