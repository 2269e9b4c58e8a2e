"""SQLite: two connections that read and then write never fail with "database is locked".

A deferred transaction that has read holds a shared lock; if another
connection then holds the write lock and waits to commit, the first one's
write would fail at once (SQLite refuses to wait where waiting could
deadlock). The store's transactions take the write lock when they begin, so
the second waits instead. The case is built with two real threads on a real
SQLite file: the writer commits only after the reader has had its chance.
"""

from __future__ import annotations

import threading
from datetime import UTC, datetime

from sqlalchemy import text

from service.store import migrate
from service.store.engine import make_engine

T0 = datetime(2026, 12, 19, 6, 0, tzinfo=UTC)


def test_a_reader_that_writes_waits_for_the_writer_instead_of_failing(tmp_path):
    engine = make_engine(f"sqlite:///{tmp_path / 'z.db'}")
    migrate.upgrade(engine)
    with engine.begin() as connection:
        connection.execute(
            text("CREATE TABLE counter (id INTEGER PRIMARY KEY, n INTEGER NOT NULL)")
        )
        connection.execute(text("INSERT INTO counter (id, n) VALUES (1, 0)"))
    writer_in = threading.Event()
    reader_read = threading.Event()
    errors: list[BaseException] = []

    def writer() -> None:
        try:
            with engine.begin() as connection:
                connection.execute(text("UPDATE counter SET n = n + 1 WHERE id = 1"))
                writer_in.set()
                reader_read.wait(1.0)  # the reader's chance to read in between
        except BaseException as exc:
            errors.append(exc)

    def reader() -> None:
        try:
            writer_in.wait(5.0)
            with engine.begin() as connection:
                n = connection.execute(text("SELECT n FROM counter WHERE id = 1")).scalar_one()
                reader_read.set()
                connection.execute(text("UPDATE counter SET n = :n WHERE id = 1"), {"n": n + 10})
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=writer), threading.Thread(target=reader)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(30.0)
    assert errors == []
    with engine.connect() as connection:
        # The reader saw the writer's commit: 1 + 10, not a lost update of 0 + 10.
        assert connection.execute(text("SELECT n FROM counter")).scalar_one() == 11
    engine.dispose()
