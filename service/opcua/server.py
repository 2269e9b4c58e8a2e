"""The OPC UA server of ``zerocal serve``: one object per robot, its accuracy, two methods.

Cell controllers and PLCs speak OPC UA more often than HTTP. The server
(asyncua) shows every robot in the store as an object under
``Objects/Machines`` (:mod:`service.opcua.model`: the address space, after
OPC 40001-1), refreshed from the store every ``refresh_s`` through the same
read model as the HTTP API (:func:`service.runs.status.robot_status`), so the two
never disagree; a robot added to the store appears at the next refresh. It
sends a ``CalibrationDueEventType`` event when a calibration is booked or
needed (:mod:`service.opcua.events`) and serves ``ForceCalibration`` and
``ReportEvent`` (:mod:`service.opcua.methods`) to the users of the API
tokens, with the tokens' roles (:mod:`service.opcua.access`).

Security: without a certificate only the ``None`` security policy is served
(messages neither signed nor encrypted, passwords in clear on the wire): bind
to loopback or a trusted cell network. With ``certificate`` and
``private_key`` (PEM or DER files) the server serves Basic256Sha256 and
Aes256Sha256RsaPss, sign and encrypt, and no longer ``None``. With
``trusted_certificates`` too, only clients whose certificate passes the trust
list open a session (:mod:`service.opcua.trust`); without it any client
certificate is accepted, and a warning says so at start.
``certificate_users`` maps X509 user certificates to API token names
(:mod:`service.opcua.access`).

The server runs in an asyncio loop; :class:`OpcuaThread` gives it a thread
of its own for the synchronous ``zerocal serve``.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable, Coroutine, Mapping
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from asyncua import Server, ua
from asyncua.crypto import uacrypto
from sqlalchemy.exc import SQLAlchemyError

from calibration.errors import InputError, ZerocalError
from service.config.certificates import TrustFolderError, scan_trust_folder
from service.config.settings import ServiceConfig
from service.opcua.access import (
    ANONYMOUS_MODES,
    RoleRuleset,
    TokenUserManager,
    certificate_logins,
)
from service.opcua.events import DueEmitter, DueWatch, declare_event_type
from service.opcua.methods import RobotMethods
from service.opcua.model import (
    RobotNodes,
    Types,
    add_robot,
    declare_types,
    machinery_of,
    machinery_values,
    values_of,
)
from service.opcua.robotics import (
    RoboticsTypes,
    add_manipulator,
    arm_model,
    axis_values,
    declare_robotics_types,
    device_values,
)
from service.opcua.trust import TrustListValidator, trust_list_validator
from service.runs.context import Store
from service.runs.monitor import Monitor
from service.runs.status import RobotStatus, robot_status
from service.store import registry
from service.store.errors import StoreError

log = logging.getLogger("zerocal.opcua")
APPLICATION_URI = "urn:zerocal:server"  # a certificate's subjectAltName URI should be this
SECURE = (
    ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
    ua.SecurityPolicyType.Aes256Sha256RsaPss_SignAndEncrypt,
)
Statuses = dict[str, RobotStatus | None]  # None: this robot's status could not be read


class OpcuaServer:
    """The OPC UA server over ``store`` (see the module docstring)."""

    def __init__(
        self,
        store: Store,
        config: ServiceConfig,
        *,
        monitor: Monitor,
        host: str = "127.0.0.1",
        port: int = 4840,
        anonymous: str = "read",
        refresh_s: float = 1.0,
        certificate: Path | None = None,
        private_key: Path | None = None,
        trusted_certificates: Path | None = None,
        certificate_users: Mapping[str, Path] | None = None,
        on_write: Callable[[], None] | None = None,
    ) -> None:
        """``port`` 0 takes a free port (see :attr:`port` once started).

        ``anonymous``: ``"read"`` lets anonymous sessions browse, read and
        subscribe; ``"off"`` refuses them. ``trusted_certificates``: the trust
        list's folder; ``certificate_users``: token name -> user certificate
        file. Both need the server's certificate. ``on_write``: called after
        every write a method took (``zerocal serve``: the daemon's wake-up).
        """
        if anonymous not in ANONYMOUS_MODES:
            raise ValueError(f"anonymous must be one of {ANONYMOUS_MODES}, got {anonymous!r}")
        if (certificate is None) != (private_key is None):
            raise ValueError("a certificate needs its private key, and a key its certificate")
        if certificate is None and (trusted_certificates is not None or certificate_users):
            raise ValueError("a trust list and certificate users need the server's certificate")
        if not refresh_s > 0:
            raise ValueError(f"refresh_s must be > 0, got {refresh_s!r}")
        self.store, self.config, self.monitor = store, config, monitor
        self.host, self.port, self.anonymous = host, port, anonymous
        self.refresh_s = refresh_s
        self.certificate, self.private_key = certificate, private_key
        self.trusted_certificates = trusted_certificates
        self.certificate_users = dict(certificate_users or {})
        self.on_write = on_write
        self._server: Server | None = None
        self._types: Types | None = None
        self._robotics: RoboticsTypes | None = None
        self._emitter: DueEmitter | None = None
        self._robots: dict[str, RobotNodes] = {}
        self._written: dict[ua.NodeId, ua.DataValue] = {}
        self._models: dict[str, str] = {}  # robot: its arm model, from the stored setup
        self._watch = DueWatch()
        self._methods = RobotMethods(store, monitor, after_write=self._refresh_soon)
        self._lock = asyncio.Lock()
        self._tasks: set[asyncio.Task[None]] = set()

    @property
    def endpoint(self) -> str:
        """The endpoint URL clients connect to (the real port once started)."""
        return f"opc.tcp://{self.host}:{self.port}/zerocal/"

    async def start(self) -> None:
        """Build the address space from the store and listen; errors of the bind raise."""
        # Bad credentials fail here, before the seconds the address space takes.
        credentials = await _credentials(self.certificate, self.private_key)
        validator = await _validator(self.trusted_certificates)
        users = certificate_logins(self.certificate_users)
        manager = TokenUserManager(
            self.store.sessions,
            self.anonymous,
            users,
            channel_check=None if validator is None else validator.check_channel,
        )
        server = Server(user_manager=manager)
        await server.init()
        server.set_server_name("zerocal")
        await server.set_application_uri(APPLICATION_URI)
        server.set_endpoint(self.endpoint)
        if credentials is not None:
            (certificate, cert_format), (key, key_format) = credentials
            await server.load_certificate(certificate, cert_format)
            await server.load_private_key(key, format=key_format)
            policies = list(SECURE)
            if validator is not None:
                server.set_certificate_validator(validator)
            else:
                log.warning(
                    "OPC UA client certificates are not checked: any client may open a session "
                    "(set [opcua] trusted_certificates)",
                    extra={"event": "opcua_clients_unchecked"},
                )
        else:
            policies = [ua.SecurityPolicyType.NoSecurity]
        server.set_security_policy(policies, permission_ruleset=RoleRuleset())
        tokens: list[type] = [ua.UserNameIdentityToken]
        if self.anonymous == "read":
            tokens.insert(0, ua.AnonymousIdentityToken)
        if users:
            tokens.append(ua.X509IdentityToken)
        server.set_identity_tokens(tokens)
        self._types = await declare_types(server)
        self._robotics = await declare_robotics_types(server, self._types.index)
        self._emitter = DueEmitter(server, await declare_event_type(server, self._types.index))
        self._server = server
        await self.refresh()  # the robots are there when start returns
        try:
            await server.start()
        except BaseException:  # asyncua has stopped what it started: nothing more to stop
            self._server = None
            raise
        if self.port == 0 and server.bserver is not None:
            self.port = server.bserver.port
        self._spawn(self._refresh_loop())
        log.info(
            "OPC UA server listening",
            extra={
                "event": "opcua_started",
                "endpoint": self.endpoint,
                "robots": len(self._robots),
            },
        )

    async def stop(self) -> None:
        """Stop refreshing and close every session and the listening socket."""
        for task in list(self._tasks):
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self._server is not None:
            await self._server.stop()
            self._server = None
        log.info("OPC UA server stopped", extra={"event": "opcua_stopped"})

    async def refresh(self) -> None:
        """Read every robot's status from the store now; write the variables; send the events."""
        async with self._lock:
            statuses = await asyncio.to_thread(self._read)
            if statuses is None:  # the store is unavailable: every robot NotAvailable
                statuses = dict.fromkeys(self._robots)
            for name, status in statuses.items():
                await self._show(name, status)
            for name in set(self._robots) - set(statuses):  # gone from the store
                await self._show(name, None)

    def _read(self) -> Statuses | None:
        """Return every robot's status at the store's now (None: the store is unavailable)."""
        now = self.store.clock()
        out: Statuses = {}
        try:
            with self.store.sessions() as session:
                for record in registry.robots(session):
                    name = record.name
                    self._models[name] = arm_model(record.setup_toml)
                    try:
                        policy = self.config.policy(name)
                        out[name] = robot_status(session, self.monitor, name, policy, now)
                    except ZerocalError as exc:  # one robot's trouble: that robot NotAvailable
                        log.error(
                            "robot status unreadable",
                            extra={"robot": name, "event": "opcua_refresh", "error": str(exc)},
                        )
                        out[name] = None
        except (StoreError, SQLAlchemyError) as exc:
            log.error("store unavailable", extra={"event": "opcua_refresh", "error": str(exc)})
            return None
        return out

    async def _show(self, name: str, status: RobotStatus | None) -> None:
        assert self._server is not None and self._types is not None and self._emitter is not None
        nodes = self._robots.get(name)
        if nodes is None:
            nodes = await add_robot(self._server, self._types, name)
            assert self._robotics is not None
            nodes.variables.update(
                await add_manipulator(self._robotics, nodes.object, name, self._types.index)
            )
            self._server.link_method(nodes.force_calibration, self._methods.force_calibration(name))
            self._server.link_method(nodes.report_event, self._methods.report_event(name))
            await self._emitter.add_robot(name, nodes.object)
            self._robots[name] = nodes
        values = machinery_values(self._types, machinery_of(status))
        values |= device_values(self._models.get(name, ""))
        if status is not None:
            values |= values_of(status, self.config.policy(name).threshold_m)
            values |= axis_values(status)
            for due in self._watch.changes(status):
                await self._emitter.emit(due)
        for key, value in values.items():
            await self._write(nodes.variables[key], value)

    async def _write(self, node: ua.NodeId, value: ua.DataValue) -> None:
        """Write ``value`` to ``node`` unless it holds it already (no change, no notification)."""
        last = self._written.get(node)
        if last is not None and (last.Value, last.StatusCode) == (value.Value, value.StatusCode):
            return
        assert self._server is not None
        await self._server.write_attribute_value(node, value)
        self._written[node] = value

    async def _refresh_loop(self) -> None:
        while True:
            await asyncio.sleep(self.refresh_s)
            try:
                await self.refresh()
            except Exception:  # the loop must outlive any one refresh; logged with its trace
                log.exception("OPC UA refresh failed", extra={"event": "opcua_refresh"})

    def _refresh_soon(self) -> None:
        """Refresh at once after a write (the event loop's thread): its events go out now."""
        if self.on_write is not None:
            self.on_write()
        self._spawn(self.refresh())

    def _spawn(self, coroutine: Coroutine[Any, Any, None]) -> None:
        task = asyncio.get_running_loop().create_task(coroutine)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)


Credential = tuple[bytes, str]  # the file's content and its format, "pem" or "der"


async def _credentials(
    certificate: Path | None, private_key: Path | None
) -> tuple[Credential, Credential] | None:
    """Return the certificate and key files' contents, checked; InputError naming a bad one."""
    if certificate is None or private_key is None:
        return None
    cert = _read_credential(certificate)
    key = _read_credential(private_key)
    try:
        await uacrypto.load_certificate(*cert)
    except ValueError as exc:
        raise InputError(certificate, f"not an X.509 certificate (PEM or DER): {exc}") from exc
    try:
        await uacrypto.load_private_key(key[0], None, key[1])
    except (ValueError, TypeError) as exc:  # TypeError: the key wants a password
        raise InputError(private_key, f"not an unencrypted private key: {exc}") from exc
    return cert, key


async def _validator(folder: Path | None) -> TrustListValidator | None:
    """Return the trust list's validator over ``folder`` (None: none); InputError naming a file."""
    if folder is None:
        return None
    try:
        trust = scan_trust_folder(folder)
    except TrustFolderError as exc:
        raise InputError(exc.path, exc.problem) from exc
    return await trust_list_validator(trust)


def _read_credential(path: Path) -> Credential:
    try:
        content = path.read_bytes()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror}") from exc
    return content, "pem" if content.lstrip().startswith(b"-----BEGIN") else "der"


class OpcuaThread:
    """Runs an :class:`OpcuaServer` in an asyncio loop of its own, in a daemon thread."""

    def __init__(self, server: OpcuaServer) -> None:
        self.server = server
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._run, name="zerocal-opcua", daemon=True)
        self._started: Future[None] = Future()

    def start(self, timeout_s: float = 60.0) -> OpcuaThread:
        """Start the server; return once it listens, or raise its startup error."""
        self._thread.start()
        try:
            self._started.result(timeout=timeout_s)
        except BaseException:
            self._thread.join(timeout=timeout_s)
            raise
        return self

    def refresh(self, timeout_s: float = 60.0) -> None:
        """Refresh from the store now (e.g. right after a scheduler tick); wait until done."""
        asyncio.run_coroutine_threadsafe(self.server.refresh(), self._loop).result(timeout_s)

    def stop(self, timeout_s: float = 60.0) -> None:
        """Stop the server cleanly and join the thread."""
        if self._thread.is_alive():
            stopping = asyncio.run_coroutine_threadsafe(self.server.stop(), self._loop)
            try:
                stopping.result(timeout_s)
            finally:
                self._loop.call_soon_threadsafe(self._loop.stop)
                self._thread.join(timeout_s)

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self.server.start())
        except BaseException as exc:  # handed to start(), which raises it in the caller
            self._started.set_exception(exc)
            self._loop.close()
            return
        self._started.set_result(None)
        try:
            self._loop.run_forever()
        finally:
            # A refresh's store read may still run in the loop's executor (asyncio.to_thread):
            # wait for it, so its connection goes back to the store before the store closes.
            # loop.close() alone would leave the thread to return it to a disposed pool.
            self._loop.run_until_complete(self._loop.shutdown_default_executor())
            self._loop.close()
