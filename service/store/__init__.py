"""zerocal's SQL store: the models, the engine and URL, the migrations, the store's errors.

- :mod:`service.store.models`: the tables (robots, runs, contacts, accuracy
  estimates, offset versions, version events, robot locks, emulated arms).
- :mod:`service.store.types`: :class:`~service.store.types.UTCDateTime`.
- :mod:`service.store.engine`: :func:`~service.store.engine.resolve_database_url`
  and :func:`~service.store.engine.make_engine`.
- :mod:`service.store.migrate`: ``upgrade``, ``current``, ``check``.
- :mod:`service.store.errors`: :class:`~service.store.errors.StoreError`.
- :mod:`service.store.registry`: the offset-version registry (robots, versions,
  the active pointer, events), with the records it hands out and its errors;
  the identity hash in :mod:`service.store.identity`.
- :mod:`service.store.locks`: one run per robot across processes (PostgreSQL
  advisory lock, SQLite lease row); ``RobotBusy``/``LockLost`` in errors.
- :mod:`service.store.history`: accuracy estimates: add, latest, a range;
  :mod:`service.store.downsample`: the same downsampled to one row per interval.
"""
