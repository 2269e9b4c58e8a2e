"""The HTTP API of ``zerocal serve`` (FastAPI), for cell controllers, operators and dashboards.

:func:`service.api.app.create_app` builds the application over an open store;
``zerocal serve`` runs it with uvicorn beside the daemon. Everything is under
``/api/v1`` (OpenAPI at ``/api/v1/openapi.json``). The routes, one module per
resource (:mod:`service.api.routes`), call the same typed functions as the CLI
(:mod:`service.commands`, :mod:`service.runs.controller_inputs`,
:mod:`service.runs.status`); what a route asks for (the context, a caller of a
role, the names in the path) is :mod:`service.api.deps`'s; the token cache and
the audit entry are :mod:`service.api.auth`'s; the bodies are
:mod:`service.api.schemas`; the statuses are decided from the errors' types in
one table (:mod:`service.api.errors`).

Imports ``commands``, ``runs``, ``drivers``, ``store``, ``config``,
``scheduling`` and ``core``; never ``cli``, ``daemon``, ``opcua`` or ``demo``.
"""
