"""``zerocal serve`` as one process: the daemon, the HTTP API and the OPC UA server together.

The daemon (:class:`service.daemon.loop.Daemon`) keeps the main thread: its
APScheduler ticks there and it owns SIGTERM and SIGINT. The HTTP API runs on
uvicorn in a thread of its own (one worker: several would each start a
scheduler), on a socket bound here first, so that a port in use is a clear
error before anything starts; the OPC UA server runs its asyncio loop in
another thread (:class:`service.opcua.server.OpcuaThread`). All three share the
store and the monitor (one cache of working-volume metrics), and a write
taken by either interface wakes the daemon at once (:meth:`Daemon.wake`). A graceful stop
stops the daemon first (a running operation retracts and is marked
aborted), then the API (requests in flight finish), then OPC UA.
"""

from __future__ import annotations

import gc
import logging
import socket
import threading
import time
from dataclasses import dataclass

import uvicorn

from calibration.errors import InputError
from service.api.app import create_app
from service.config.settings import ApiConfig, ServiceConfig
from service.core.clock import Clock
from service.daemon.loop import Daemon
from service.opcua.server import OpcuaServer, OpcuaThread
from service.runs.context import Store

log = logging.getLogger("zerocal.serve")
START_TIMEOUT_S = 15.0


class ListenError(InputError):
    """An interface cannot listen where it is configured to (the address and why are named)."""


@dataclass(frozen=True)
class Listening:
    """Where the interfaces listen (for the log line and the tests)."""

    api: str | None  # http(s)://host:port/api/v1
    opcua: str | None  # opc.tcp://host:port/zerocal/


class ApiThread:
    """The HTTP API on uvicorn in a thread, on a socket bound before it starts."""

    def __init__(self, store: Store, config: ServiceConfig, daemon: Daemon) -> None:
        api = config.api
        self.sock = bind(api.host, api.port)
        app = create_app(
            store,
            config,
            monitor=daemon.monitor,
            max_body_bytes=api.max_body_bytes,
            on_write=daemon.wake,
        )
        self.server = uvicorn.Server(
            uvicorn.Config(
                app,
                log_config=None,  # our JSON handler on the root logger
                access_log=False,  # writes are in the audit log; reads would flood the log
                ssl_certfile=None if api.tls_cert is None else str(api.tls_cert),
                ssl_keyfile=None if api.tls_key is None else str(api.tls_key),
                timeout_graceful_shutdown=10,
            )
        )
        self.thread = threading.Thread(target=self._run, name="zerocal-api", daemon=True)
        self.failure: BaseException | None = None
        self.url = _url(api, self.sock)

    def _run(self) -> None:
        try:
            self.server.run(sockets=[self.sock])
        except BaseException as exc:  # SystemExit on a startup failure: kept for start()
            self.failure = exc
            log.error("the API stopped", extra={"event": "api", "error": repr(exc)})

    def start(self) -> None:
        """Start serving; return once uvicorn has started (or raise why it did not)."""
        self.thread.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while not self.server.started and self.thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        if not self.server.started:
            self.server.should_exit = True
            self.sock.close()
            raise ListenError(self.url, f"the API did not start: {self.failure!r}")

    def stop(self) -> None:
        """Stop after the requests in flight; join the thread."""
        self.server.should_exit = True
        self.thread.join(START_TIMEOUT_S)
        self.sock.close()


def bind(host: str, port: int) -> socket.socket:
    """Return a listening TCP socket on ``host:port``; ListenError naming it if it cannot."""
    try:
        info = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
        sock = socket.socket(info[0], info[1], info[2])
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(info[4])
        sock.listen(2048)
    except OSError as exc:
        raise ListenError(f"{host}:{port}", f"cannot listen: {exc.strerror or exc}") from exc
    sock.set_inheritable(True)
    return sock


def _url(api: ApiConfig, sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    scheme = "https" if api.tls_cert is not None else "http"
    shown = f"[{host}]" if ":" in host else host
    return f"{scheme}://{shown}:{port}/api/v1"


class Service:
    """The daemon with its interfaces (see the module docstring)."""

    def __init__(self, store: Store, config: ServiceConfig, *, clock: Clock) -> None:
        self.store, self.config = store, config
        self.daemon = Daemon(store, config, clock=clock)
        self.api: ApiThread | None = None
        self.opcua: OpcuaThread | None = None

    def start_interfaces(self) -> Listening:
        """Start the HTTP API and the OPC UA server as configured; return where they listen."""
        try:
            if self.config.api.enabled:
                self.api = ApiThread(self.store, self.config, self.daemon)
                self.api.start()
            if self.config.opcua.enabled:
                opcua = self.config.opcua
                server = OpcuaServer(
                    self.store,
                    self.config,
                    monitor=self.daemon.monitor,
                    host=opcua.host,
                    port=opcua.port,
                    anonymous=opcua.anonymous,
                    refresh_s=opcua.refresh_s,
                    certificate=opcua.certificate,
                    private_key=opcua.private_key,
                    trusted_certificates=opcua.trusted_certificates,
                    certificate_users=opcua.certificate_users,
                    on_write=self.daemon.wake,
                )
                self.opcua = OpcuaThread(server)
                self.opcua.start()
        except BaseException:
            self.stop_interfaces()
            raise
        listening = Listening(
            api=None if self.api is None else self.api.url,
            opcua=None if self.opcua is None else self.config.opcua.endpoint,
        )
        log.info(
            "interfaces listening",
            extra={"event": "listening", "api": listening.api, "opcua": listening.opcua},
        )
        return listening

    def stop_interfaces(self) -> None:
        """Stop the API, then OPC UA (each only if it started)."""
        if self.api is not None:
            self.api.stop()
            self.api = None
        if self.opcua is not None:
            self.opcua.stop()
            self.opcua = None

    def run(self) -> None:
        """Serve until SIGTERM or SIGINT: interfaces up, the daemon ticking, then all stopped."""
        self.start_interfaces()
        freeze_startup_heap()
        try:
            self.daemon.serve()
        finally:
            self.stop_interfaces()


def freeze_startup_heap() -> None:
    """Move every object alive now out of the garbage collector's sight (``gc.freeze``).

    After start the process holds about 240,000 tracked objects that live as
    long as it does (the imported modules: numpy, Pinocchio, SQLAlchemy,
    FastAPI, asyncua, their caches); each full collection walked them all,
    140 ms at a time in the serve process under load (265-590 ms measured in
    a loaded process here), stalling every request in flight. Frozen, a full
    collection walks only what was made since. Cycles among the frozen
    objects are never freed, which for the modules' own objects costs nothing.
    """
    gc.collect()
    gc.freeze()
