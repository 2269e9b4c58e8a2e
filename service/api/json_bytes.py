"""JSON bodies encoded directly, for the large replies (a history page of 1,000 rows).

FastAPI validates a route's return value against its ``response_model`` and
then serialises the model: for a page of 1,000 estimates that is about 7 ms
of CPU, more than reading the rows. A route that returns a
:class:`fastapi.Response` skips both, so such a route encodes its reply here
with orjson (about 0.7 ms) and keeps its ``response_model`` in the decorator
for the OpenAPI document. The bytes are the ones pydantic would give: keys in
the model's field order, aware times in UTC written with ``Z``, microseconds
only when there are some, floats as their shortest round-trip form, NaN and
infinity as null (tests/service/api/test_api_reads.py compares the two; the
fuzz test checks every reply against the document).
"""

from __future__ import annotations

from collections.abc import Mapping

import orjson
from fastapi import Response

MEDIA_TYPE = "application/json"


def json_reply(doc: Mapping[str, object], *, status_code: int = 200) -> Response:
    """Return ``doc`` (dicts, lists, str, int, float, None, aware datetimes) as a JSON reply."""
    return Response(encoded(doc), status_code=status_code, media_type=MEDIA_TYPE)


def encoded(doc: Mapping[str, object]) -> bytes:
    """Return the JSON bytes of ``doc`` as pydantic writes them (see the module docstring)."""
    return orjson.dumps(doc, option=orjson.OPT_UTC_Z)
