"""On SQLite, a write that announces itself wakes the pollers of other processes' engines.

A real SQLite file, migrated; the :class:`~service.store.wake.Poller` reads it
through its own engine, as ``zerocal serve`` does while the CLI writes through
another (the end-to-end case, two processes: tests/service/test_serve_wakeup.py).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from sqlalchemy import select, text
from sqlalchemy.orm import Session

from service.store.engine import make_engine
from service.store.migrate import upgrade
from service.store.models import StoreWake
from service.store.wake import POLL_S, Poller, announce

WAIT_S = 10 * POLL_S


def _migrated(path: Path) -> str:
    url = f"sqlite:///{path}"
    engine = make_engine(url)
    try:
        upgrade(engine)
    finally:
        engine.dispose()
    return url


def test_a_committed_announcement_wakes_the_poller_and_a_rolled_back_one_does_not(tmp_path):
    url = _migrated(tmp_path / "z.db")
    writer, reader = make_engine(url), make_engine(url)
    notices: list[str] = []
    woken = threading.Event()

    def noticed(robot: str) -> None:
        notices.append(robot)
        woken.set()

    poller = Poller(reader, noticed).start()
    try:
        assert poller.listening.wait(WAIT_S)
        with Session(writer) as session:  # rolled back: nothing to see
            announce(session, "cell1")
            session.rollback()
        time.sleep(3 * POLL_S)
        assert notices == []
        with Session(writer) as session, session.begin():
            announce(session, "cell1")
        assert woken.wait(WAIT_S), "the poller did not see the committed write"
        assert notices == [""]
    finally:
        poller.stop()
        writer.dispose()
        reader.dispose()


def test_a_store_without_the_counters_row_gets_it_at_the_first_announcement(tmp_path):
    url = _migrated(tmp_path / "z.db")
    engine = make_engine(url)
    try:
        with Session(engine) as session, session.begin():
            assert session.scalars(select(StoreWake.counter)).all() == [0]  # 0011's row
            session.execute(text("DELETE FROM store_wake"))
            announce(session, "cell1")
            announce(session, "cell1")
        with Session(engine) as session:
            assert session.scalars(select(StoreWake.counter)).all() == [2]
    finally:
        engine.dispose()
