"""The API's routes, one module per resource of the URL (after the full-stack FastAPI template).

- :mod:`~service.api.routes.health`: ``/health``, the only route without a token.
- :mod:`~service.api.routes.robots`: ``/robots``, a robot's status, accuracy and
  estimate history, and the events and observations a controller reports about it.
- :mod:`~service.api.routes.runs`: a robot's runs, a run with its contacts, and a
  forced calibration (a planned run).
- :mod:`~service.api.routes.versions`: the offset versions, the active one, a
  version's URDF; activate and roll back.
- :mod:`~service.api.routes.schedule`: the production plan and the jobs run under it.
- :mod:`~service.api.routes.audit`: the writes made through the interfaces.
- :mod:`~service.api.routes.metrics`: the fleet in the Prometheus text format.

Each module's ``router`` (the metrics' is built over the context,
:func:`~service.api.routes.metrics.metrics_router`) is included by
:func:`service.api.app.create_app` under ``/api/v1``.
The OpenAPI tags stay by what a route does (``read``, ``write``, ``health``,
``metrics``); the role a route needs is in its signature (:mod:`service.api.deps`).
A route module imports the modules of ``service.api`` beside this package, never
another route module nor :mod:`service.api.app`.
"""
