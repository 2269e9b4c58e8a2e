"""The HTTP API of ``zerocal serve`` (FastAPI), for cell controllers, operators and dashboards.

:func:`service.api.app.create_app` builds the application over an open store;
``zerocal serve`` runs it with uvicorn beside the daemon. Everything is under
``/api/v1`` (OpenAPI at ``/api/v1/openapi.json``). The routes call the same
typed functions as the CLI (:mod:`service.commands`,
:mod:`service.runs.controller_inputs`, :mod:`service.runs.status`); the statuses are
decided from the errors' types in one table (:mod:`service.api.errors`);
tokens and roles are :mod:`service.api.auth`'s.
"""
