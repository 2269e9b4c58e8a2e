"""What the routes work on: the open store, its read view, the config, the monitor, the caches.

:class:`ApiContext` is built once by :func:`service.api.app.create_app` and kept
in the application's state; the routes receive it through
:data:`service.api.deps.Context`.
"""

from __future__ import annotations

from dataclasses import dataclass

from service.api.auth import TokenCache
from service.config.settings import ServiceConfig
from service.runs.context import Store
from service.runs.monitor import Monitor
from service.runs.operations import Operations
from service.runs.status import AccuracyCache
from service.store.downsample import BucketCache
from service.store.engine import SQLITE_BEGIN


@dataclass(frozen=True, kw_only=True)
class ApiContext:
    """What the routes work on: the open store (its clock is the API's), config, monitor.

    ``reads`` is the same store for the routes that only read: on SQLite its
    transactions begin deferred, so reads share the database instead of each
    taking its write lock (the store's default, right for writers) and
    queueing behind one another and behind every write. ``accuracy`` is the
    reads' memory of each robot's newest estimate
    (:class:`service.runs.status.AccuracyCache`: a write is seen by the next read);
    ``buckets`` the whole intervals of recent downsampled history reads
    (:class:`service.store.downsample.BucketCache`, checked by a count at
    every read); ``tokens`` the live tokens looked up in the last second
    (:class:`TokenCache`).
    """

    store: Store
    reads: Store
    config: ServiceConfig
    monitor: Monitor
    accuracy: AccuracyCache
    buckets: BucketCache
    tokens: TokenCache

    @classmethod
    def over(cls, store: Store, config: ServiceConfig, monitor: Monitor) -> ApiContext:
        """Return the context of ``store``, its read view and accuracy cache made here."""
        engine = store.engine.execution_options(**{SQLITE_BEGIN: "BEGIN"})
        reads = Store(engine, store.clock, Operations(engine, clock=store.clock))
        return cls(
            store=store,
            reads=reads,
            config=config,
            monitor=monitor,
            accuracy=AccuracyCache(),
            buckets=BucketCache(),
            tokens=TokenCache(),
        )
