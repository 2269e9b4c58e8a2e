"""The robot objects' methods: ``ForceCalibration(Reason)`` and ``ReportEvent(Kind)``.

Each calls the command the CLI and the HTTP API call (:func:`service.commands.robot.robot_force`,
:func:`service.runs.controller_inputs.report_event`) with the calling user's
token name as who, and appends the write to the audit log with that token, in
the same transaction as the write.
The store work runs in a worker thread (the server's event loop goes on
serving reads meanwhile).

Outcomes as OPC UA status codes, decided here and only here:

- the caller's role does not allow it (or anonymous, or its token revoked
  since the session opened): ``BadUserAccessDenied``;
- a missing, extra or non-string argument: ``BadArgumentsMissing``,
  ``BadTooManyArguments``, ``BadTypeMismatch``;
- bad input (an empty or overlong reason, an unknown event kind, a
  calibration already planned): ``BadInvalidArgument``;
- the store unavailable: ``BadResourceUnavailable``.

A Bad outcome writes nothing and carries its message in the call result's
``InputArgumentDiagnosticInfos`` (``AdditionalInfo``), and in the log.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Sequence
from typing import Any

from asyncua import ua
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from calibration.errors import InputError, ZerocalError
from service.commands.robot import robot_force
from service.opcua.access import AccessDenied, check_role
from service.opcua.model import status_code
from service.runs.context import Store
from service.runs.controller_inputs import report_event
from service.runs.monitor import Monitor
from service.store.errors import StoreError
from service.store.models import TokenRole
from service.store.tokens import TokenRecord, record_write

log = logging.getLogger("zerocal.opcua")
MAX_REASON = 1000  # characters: a reason, not a document
NO_RUN = -1

Handler = Callable[..., Any]


class RobotMethods:
    """The handlers of the robot methods, over one store and monitor."""

    def __init__(
        self, store: Store, monitor: Monitor, after_write: Callable[[], None] | None = None
    ) -> None:
        """``after_write``: called (in the event loop) after every successful write."""
        self.store = store
        self.monitor = monitor
        self.after_write = after_write

    def force_calibration(self, robot: str) -> Handler:
        """Return the ``ForceCalibration`` handler of ``robot``'s object."""

        async def handler(_parent: ua.NodeId, *args: ua.Variant) -> Any:
            return await self._call(
                robot, "ForceCalibration", TokenRole.OPERATOR, args, self._force
            )

        return handler

    def report_event(self, robot: str) -> Handler:
        """Return the ``ReportEvent`` handler of ``robot``'s object."""

        async def handler(_parent: ua.NodeId, *args: ua.Variant) -> Any:
            return await self._call(robot, "ReportEvent", TokenRole.CONTROLLER, args, self._report)

        return handler

    async def _call(
        self,
        robot: str,
        action: str,
        needed: TokenRole,
        args: Sequence[ua.Variant],
        work: Callable[[str, TokenRecord, str], list[ua.Variant]],
    ) -> list[ua.Variant] | ua.CallMethodResult:
        def authorized() -> list[ua.Variant]:
            token = check_role(self.store.sessions, needed, action)  # the user: a context var
            return work(robot, token, _one_string(args))

        try:
            # to_thread copies the context: the calling user goes along.
            out = await asyncio.to_thread(authorized)
        except AccessDenied as exc:
            return _refused(robot, action, ua.StatusCodes.BadUserAccessDenied, str(exc), args)
        except _ArgumentError as exc:
            return _refused(robot, action, exc.code, str(exc), args)
        except InputError as exc:
            return _refused(robot, action, ua.StatusCodes.BadInvalidArgument, str(exc), args)
        except (StoreError, SQLAlchemyError) as exc:
            return _refused(robot, action, ua.StatusCodes.BadResourceUnavailable, str(exc), args)
        except ZerocalError as exc:  # any other of ours: refused whole, said why
            return _refused(robot, action, ua.StatusCodes.BadInternalError, str(exc), args)
        if self.after_write is not None:
            self.after_write()
        return out

    def _force(self, robot: str, token: TokenRecord, reason: str) -> list[ua.Variant]:
        if not reason.strip():
            raise InputError("Reason", "say why the calibration is forced")
        if len(reason) > MAX_REASON:
            raise InputError("Reason", f"at most {MAX_REASON} characters, got {len(reason)}")
        run = robot_force(
            self.store,
            robot,
            reason=reason,
            who=token.name,
            audit=self._audit(
                token, "force_calibration", robot, lambda r: {"run": r.id, "reason": reason}
            ),
        )
        log.info(
            "calibration forced over OPC UA",
            extra={"robot": robot, "event": "forced", "who": token.name, "run": run.id},
        )
        return [ua.Variant(run.id, ua.VariantType.Int64)]

    def _report(self, robot: str, token: TokenRecord, kind: str) -> list[ua.Variant]:
        outcome = report_event(
            self.store,
            self.monitor,
            robot,
            kind,
            at=None,
            who=token.name,
            audit=self._audit(
                token,
                "report_event",
                robot,
                lambda o: {"kind": o.kind, "event": o.event_id, "request": o.request},
            ),
        )
        log.info(
            "controller event over OPC UA",
            extra={"robot": robot, "event": "reported", "who": token.name, "kind": kind},
        )
        run = outcome.request_run_id
        return [
            ua.Variant(outcome.event_id, ua.VariantType.Int64),
            ua.Variant(outcome.request or "", ua.VariantType.String),
            ua.Variant(NO_RUN if run is None else run, ua.VariantType.Int64),
        ]

    def _audit(
        self,
        token: TokenRecord,
        action: str,
        robot: str,
        detail: Callable[[Any], dict[str, Any]],
    ) -> Callable[[Session, Any], None]:
        """Return the hook that appends the write to the audit log in the write's transaction."""

        def hook(session: Session, outcome: Any) -> None:
            record_write(
                session,
                token,
                action,
                robot=robot,
                detail={"interface": "opcua"} | detail(outcome),
                clock=self.store.clock,
            )

        return hook


class _ArgumentError(Exception):
    """The call's arguments are not one string: carries the status code to answer."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


def _one_string(args: Sequence[ua.Variant]) -> str:
    """Return the call's single String argument; _ArgumentError if it is not that."""
    if not args:
        raise _ArgumentError(ua.StatusCodes.BadArgumentsMissing, "expected 1 String argument")
    if len(args) > 1:
        raise _ArgumentError(
            ua.StatusCodes.BadTooManyArguments, f"expected 1 String argument, got {len(args)}"
        )
    value = args[0].Value if isinstance(args[0], ua.Variant) else args[0]
    if not isinstance(value, str):
        raise _ArgumentError(
            ua.StatusCodes.BadTypeMismatch, f"expected a String, got {type(value).__name__}"
        )
    return value


def _refused(
    robot: str, action: str, code: int, message: str, args: Sequence[ua.Variant]
) -> ua.CallMethodResult:
    log.warning(
        "OPC UA call refused",
        extra={
            "robot": robot,
            "event": "refused",
            "action": action,
            "status": ua.StatusCode(ua.UInt32(code)).name,
            "detail": message,
        },
    )
    status = status_code(code)
    # Per argument: its own fault, or Good when the refusal is not about it.
    own = code in (ua.StatusCodes.BadInvalidArgument, ua.StatusCodes.BadTypeMismatch)
    result = ua.CallMethodResult()
    result.StatusCode = status
    result.InputArgumentResults = [
        status if own else status_code(ua.StatusCodes.Good) for _ in args
    ]
    result.InputArgumentDiagnosticInfos = [
        ua.DiagnosticInfo(AdditionalInfo=ua.String(message)) for _ in args
    ]
    return result
