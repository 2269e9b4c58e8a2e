"""The service's structured logs: one strict JSON object a line."""

from __future__ import annotations

import io
import json
import logging
import threading
import time

from service.core.logs import configure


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


def test_apscheduler_s_warnings_are_json_lines_too():
    # A real scheduler's skipped run: APScheduler logs it, in the same JSON.
    from apscheduler.schedulers.background import BackgroundScheduler

    out = io.StringIO()
    configure("info", out)
    scheduler = BackgroundScheduler()
    started, release = threading.Event(), threading.Event()

    def slow() -> None:
        started.set()
        release.wait(5)

    job = scheduler.add_job(slow, "interval", seconds=0.2, max_instances=1)
    scheduler.start()
    try:
        assert started.wait(5)
        deadline = time.monotonic() + 5
        while "skipped" not in out.getvalue() and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        release.set()
        job.remove()
        scheduler.shutdown(wait=True)
    lines = out.getvalue().splitlines()
    assert lines and all(json.loads(line)["logger"].startswith("apscheduler") for line in lines)
    assert any("skipped" in json.loads(line)["message"] for line in lines)
    logging.getLogger("apscheduler.scheduler").info("not shown: below warning")
    assert out.getvalue().splitlines() == lines


def test_the_interfaces_servers_log_json_lines_at_warning_and_above():
    out = io.StringIO()
    configure("debug", out)
    for name in ("uvicorn.error", "asyncua.server.uaprocessor"):
        logging.getLogger(name).info("not shown: below warning")
        logging.getLogger(name).warning("a client went away")
    docs = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [(d["logger"], d["level"]) for d in docs] == [
        ("uvicorn.error", "warning"),
        ("asyncua.server.uaprocessor", "warning"),
    ]
