"""A stopped OPC UA server has no store read left running: its connections are back first.

The refresh reads the store in a worker thread (``asyncio.to_thread``);
cancelling the refresh does not stop that thread. The server's thread must
wait for it before it ends, or the read would hand its connection back to a
store already closed (on PostgreSQL: a connection dropped while open, seen
as psycopg's ResourceWarning in a later test). The slow read is injected (a
wrapper that sleeps before the real read): a real store read is too fast to
be caught mid-way on demand.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from service.runs.context import open_store
from service.store import migrate
from tests.service.opcua.conftest import serving

READ_S = 3.0  # the injected read: longer than the server's own stop (0.6 s was not)


def test_stop_waits_for_a_store_read_in_flight(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'store.db'}"
    with open_store(url, environ={}, config={}) as store:
        migrate.upgrade(store.engine)
    reading, done = threading.Event(), threading.Event()
    with serving(url, refresh_s=0.05) as cell:
        server = cell.thread.server
        real_read = server._read

        def slow_read():
            reading.set()
            time.sleep(READ_S)
            try:
                return real_read()
            finally:
                done.set()

        server._read = slow_read  # type: ignore[method-assign]
        assert reading.wait(10), "no refresh read the store"
    # serving() has stopped the thread and closed the store: the read must be over.
    assert done.is_set(), "the server stopped with a store read still running"
