"""Who calls: the bearer token, how long a live one is trusted, and the audit entry of a write.

Every route but ``/health`` needs ``Authorization: Bearer <token>`` (a token
of ``zerocal token add``; the store keeps only its sha256). A live token, once
looked up, is trusted for :data:`TOKEN_TRUST_S` (1 s) before it is looked up
again (:class:`TokenCache`): the lookup (a session and a query) was about
1 ms of CPU on every request. So a revoked token (``zerocal token revoke``,
another process) stops working within 1 s; an unknown or revoked one is
never kept, and is refused at once. The routes ask for a caller of a role
through :mod:`service.api.deps` (401 without a live token, 403 for a role
that may not).

Each write names the token as its ``who`` and appends an audit entry
(:func:`service.store.tokens.record_write`) in the write's own transaction,
through the commands' ``audit`` hook (:func:`audit`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from sqlalchemy.orm import Session

from service.runs.context import Store
from service.store import tokens
from service.store.tokens import TokenRecord

T = TypeVar("T")
TOKEN_TRUST_S = 1.0  # a live token is looked up again after this long [s]
TOKEN_CACHE_SIZE = 1024  # live tokens kept at most (then all are forgotten)


class TokenCache:
    """The live tokens looked up in the last ``trust_s`` seconds, by their secret's sha256.

    ``clock`` gives monotonic seconds (injected so that a test can move it).
    Only live tokens are kept, at most :data:`TOKEN_CACHE_SIZE` (past that the
    cache starts empty again); a lookup that finds none is never kept.
    """

    def __init__(
        self, *, trust_s: float = TOKEN_TRUST_S, clock: Callable[[], float] = time.monotonic
    ) -> None:
        if not (math.isfinite(trust_s) and trust_s >= 0):
            raise ValueError(f"trust_s must be a finite number >= 0, got {trust_s!r}")
        self.trust_s, self.clock = trust_s, clock
        self._lock = threading.Lock()
        self._live: dict[str, tuple[float, TokenRecord]] = {}

    def kept(self, secret: str) -> TokenRecord | None:
        """Return the live token of ``secret`` if one was looked up within ``trust_s``; else None.

        No I/O: the event loop may call it.
        """
        digest = tokens.secret_hash(secret)
        with self._lock:
            kept = self._live.get(digest)
        if kept is not None and 0 <= self.clock() - kept[0] < self.trust_s:
            return kept[1]
        return None

    def lookup(self, reads: Store, secret: str) -> TokenRecord | None:
        """Return the live token of ``secret`` (kept, or from the store); None if there is none."""
        found = self.kept(secret)
        if found is not None:
            return found
        digest = tokens.secret_hash(secret)
        now = self.clock()
        with reads.sessions() as session:
            record = tokens.authenticate(session, secret)
        with self._lock:
            if record is None:
                self._live.pop(digest, None)
                return None
            if len(self._live) >= TOKEN_CACHE_SIZE:
                self._live.clear()
            self._live[digest] = (now, record)
        return record


def audit(
    store: Store,
    caller: TokenRecord,
    action: str,
    robot: str,
    detail: Callable[[T], Mapping[str, Any]],
) -> Callable[[Session, T], None]:
    """Return the commands' ``audit`` hook: an entry of ``caller``'s ``action`` on ``robot``.

    ``detail(result)`` gives what to keep of the write (ids, the request's fields).
    """

    def record(session: Session, result: T) -> None:
        tokens.record_write(
            session, caller, action, robot=robot, detail=detail(result), clock=store.clock
        )

    return record
