"""``zerocal token``: a token printed once, listed without its secret, revoked at once."""

from __future__ import annotations

import json
from pathlib import Path

from service.cli.main import run
from service.runs.context import open_store
from service.store import tokens


def test_add_list_revoke(tmp_path: Path, capsys):
    url = f"sqlite:///{tmp_path / 'z.db'}"
    assert (
        run(["token", "add", "mes", "--role", "controller", "--json", "--database-url", url]) == 0
    )
    doc = json.loads(capsys.readouterr().out)
    assert (doc["name"], doc["role"]) == ("mes", "controller") and doc["token"].startswith("zc_")
    assert run(["token", "list", "--json", "--database-url", url]) == 0
    listed = capsys.readouterr().out
    assert doc["token"] not in listed and json.loads(listed)[0]["name"] == "mes"
    with open_store(url, environ={}, config={}) as store, store.sessions() as session:
        assert tokens.authenticate(session, doc["token"]) is not None
    assert run(["token", "revoke", "mes", "--database-url", url]) == 0
    assert "revoked at" in capsys.readouterr().out
    with open_store(url, environ={}, config={}) as store, store.sessions() as session:
        assert tokens.authenticate(session, doc["token"]) is None
    assert run(["token", "revoke", "mes", "--database-url", url]) == 2
    assert "token 'mes': revoked already" in capsys.readouterr().err
    assert run(["token", "add", "mes", "--role", "read", "--database-url", url]) == 2
    assert "a token of this name exists" in capsys.readouterr().err
