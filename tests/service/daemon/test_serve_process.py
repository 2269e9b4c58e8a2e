"""``zerocal serve`` as a real process with its interfaces: the API and OPC UA up, then down.

One process on a SQLite file: it logs where it listens, answers the API's
health and an authenticated read, serves the OPC UA namespace, and on
SIGTERM stops all three and exits 0. A port already taken is refused at
start naming the address, before anything runs.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
from asyncua import Client

from service.commands.robot import robot_add
from service.runs.context import open_store
from service.store import tokens
from service.store.models import TokenRole
from tests.support.cells import EXAMPLE
from tests.support.paths import ROOT

ROOT = ROOT
ZEROCAL = Path(sys.executable).with_name("zerocal")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _listening(process: subprocess.Popen[str]) -> dict[str, str]:
    deadline = time.monotonic() + 60
    assert process.stderr is not None
    for line in process.stderr:
        doc = json.loads(line)
        if doc.get("event") == "listening":
            return doc
        assert time.monotonic() < deadline, "the service did not report its interfaces"
    raise AssertionError(f"the service exited {process.wait()} before listening")


async def _browse(endpoint: str) -> int:
    client = Client(endpoint, timeout=10)
    async with client:
        return await client.get_namespace_index("urn:zerocal")


def test_serve_runs_the_api_and_opcua_and_stops_them_on_sigterm(tmp_path: Path):
    url = f"sqlite:///{tmp_path / 'z.db'}"
    with open_store(url, environ={}, config={}) as store:
        robot_add(store, "cell1", setup=EXAMPLE, driver="sim", who="test")
        with store.sessions.begin() as session:
            _, secret = tokens.add_token(session, "dash", TokenRole.READ, clock=store.clock)
    opcua_port = _free_port()
    config = tmp_path / "zerocal.toml"
    config.write_text(
        f"[service]\ntick_s = 3600\n\n[api]\nport = 0\n\n[opcua]\nport = {opcua_port}\n",
        encoding="utf-8",
    )
    env = {**os.environ, "ZEROCAL_DATABASE_URL": url}
    process = subprocess.Popen(
        [str(ZEROCAL), "serve", "--config", str(config)],
        cwd=ROOT,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        listening = _listening(process)
        api = listening["api"]
        assert api.startswith("http://127.0.0.1:") and api.endswith("/api/v1")
        assert listening["opcua"] == f"opc.tcp://127.0.0.1:{opcua_port}/zerocal/"
        with httpx.Client(base_url=api, timeout=10) as http:
            assert http.get("/health").json()["status"] == "ok"
            assert http.get("/robots").status_code == 401
            robots = http.get("/robots", headers={"Authorization": f"Bearer {secret}"})
            assert robots.status_code == 200 and "cell1" in robots.text
        assert asyncio.run(_browse(listening["opcua"])) > 0
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=60) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        if process.stderr is not None:
            process.stderr.close()
    with socket.socket() as sock:  # the OPC UA port is free again: nothing listens on it
        # SO_REUSEADDR: the closed connections' TIME_WAIT entries (which side closed
        # first is TCP's business) do not block a new listener; a live one would.
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(("127.0.0.1", opcua_port))
        sock.listen()


def test_a_port_in_use_is_refused_at_start_naming_it(tmp_path: Path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(
            [
                str(ZEROCAL),
                "serve",
                "--port",
                str(port),
                "--database-url",
                f"sqlite:///{tmp_path / 'z.db'}",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert done.returncode == 2, done.stderr
    assert f"127.0.0.1:{port}: cannot listen" in done.stderr
