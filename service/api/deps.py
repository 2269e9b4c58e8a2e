"""What a route's signature asks for: the context, a caller of a role, the names in the path.

As in the full-stack FastAPI template, each is an ``Annotated`` alias a route
names as a parameter's type:

- :data:`Context`: the application's :class:`~service.api.context.ApiContext`.
- :data:`Reader`, :data:`Controller`, :data:`Operator`: the caller's live token
  (:class:`service.store.tokens.TokenRecord`), of a role that may read, report
  (the plan, events, observations) or operate (forced calibrations,
  activations, rollbacks). No token, a malformed header, an unknown or revoked
  token: 401 with ``WWW-Authenticate: Bearer``; a role that may not: 403
  (:data:`service.store.tokens.GRANTS`; an operator is not a controller).
- :data:`RobotName`, :data:`VersionNumber`, :data:`RunId`: the path's
  parameters, checked (422) before the store is asked.

:func:`known_robot` is what every write does first, so that an unknown robot
is a 404 whatever the body says.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, Path, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException

from service.api.context import ApiContext
from service.store import registry
from service.store.models import NAME_LENGTH, TokenRole
from service.store.registry import ROBOT_NAME
from service.store.tokens import TokenRecord

MAX_ID = 2**31 - 1  # the store's integer keys: a larger one names nothing


# The dependencies below are async where they do no I/O: FastAPI runs a sync
# dependency in its thread pool, and each hand-over to a worker thread and back
# cost more CPU (the queue, the condition, the loop's wake-up) than the work.
async def context(request: Request) -> ApiContext:
    """Return the application's context (set by :func:`service.api.app.create_app`)."""
    found: ApiContext = request.app.state.zerocal
    return found


Context = Annotated[ApiContext, Depends(context)]

bearer = HTTPBearer(
    auto_error=False,
    scheme_name="bearer",
    description="A token of `zerocal token add NAME --role read|controller|operator`.",
)
CHALLENGE = {"WWW-Authenticate": "Bearer"}


async def authenticated(
    ctx: Context,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> TokenRecord:
    """Return the caller's live token; 401 when there is none.

    A token trusted still (:class:`service.api.auth.TokenCache`) is answered on
    the event loop; the store's lookup runs in the thread pool (it is a query).
    """
    if credentials is None:
        raise HTTPException(
            401, "no token: send Authorization: Bearer <token> (zerocal token add)", CHALLENGE
        )
    record = ctx.tokens.kept(credentials.credentials)
    if record is None:
        record = await run_in_threadpool(ctx.tokens.lookup, ctx.reads, credentials.credentials)
    if record is None:
        raise HTTPException(401, "unknown or revoked token", CHALLENGE)
    return record


def _needs(role: TokenRole) -> Callable[[TokenRecord], Awaitable[TokenRecord]]:
    async def check(caller: Annotated[TokenRecord, Depends(authenticated)]) -> TokenRecord:
        if not caller.allows(role):
            raise HTTPException(
                403,
                f"token {caller.name!r} has role {caller.role.value}; "
                f"this needs the {role.value} role",
            )
        return caller

    check.__name__ = f"needs_{role.value}"
    return check


Reader = Annotated[TokenRecord, Depends(_needs(TokenRole.READ))]
Controller = Annotated[TokenRecord, Depends(_needs(TokenRole.CONTROLLER))]
Operator = Annotated[TokenRecord, Depends(_needs(TokenRole.OPERATOR))]

RobotName = Annotated[
    str,
    Path(
        pattern=f"^{ROBOT_NAME.pattern}$",
        max_length=NAME_LENGTH,
        description="the robot's name in the store",
    ),
]
VersionNumber = Annotated[int, Path(ge=0, le=MAX_ID, description="the version number")]
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="the run's id")]


def known_robot(ctx: ApiContext, name: str) -> None:
    """Return when robot ``name`` is in the store; UnknownRobot (404) when it is not."""
    with ctx.reads.sessions() as session:
        registry.robot_row(session, name)
