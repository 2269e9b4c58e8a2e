"""``zerocal db upgrade`` and ``zerocal db current``, both backends.

In-process through the entry point (:func:`hostile.zerocal`); the installed
script as a process for its exit status on an unreachable database and for
services that start at once.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from sqlalchemy import text

from calibration.errors import InputError
from service.cli.main import run
from service.store import migrate
from service.store.engine import ENV_VAR, make_engine, resolve_database_url
from tests.support.hostile import EXE, GUARD_S, error_line, script, zerocal

# Services starting at once against one fresh database.
N_STARTING = 3


def _json(run: subprocess.CompletedProcess[str]) -> dict:
    assert run.returncode == 0, run.stderr
    assert run.stderr == ""
    doc = json.loads(run.stdout)
    assert isinstance(doc, dict)
    return doc


def test_db_upgrade_and_current_with_json(tmp_path: Path, database_url: str):
    head = migrate.head()
    work = tmp_path / "work"
    work.mkdir()
    url = ("--database-url", database_url)
    before = _json(zerocal("db", "current", *url, "--json", cwd=work))
    assert (before["revision"], before["head"], before["up_to_date"]) == (None, head, False)
    first = _json(zerocal("db", "upgrade", *url, "--json", cwd=work))
    assert (first["before"], first["revision"], first["upgraded"]) == (None, head, True)
    second = _json(zerocal("db", "upgrade", *url, "--json", cwd=work))
    assert (second["before"], second["revision"], second["upgraded"]) == (head, head, False)
    after = _json(zerocal("db", "current", *url, "--json", cwd=work))
    assert (after["revision"], after["up_to_date"]) == (head, True)
    assert not list(work.iterdir())  # the database named, no zerocal.db here


def test_db_current_in_words(tmp_path: Path, database_url: str):
    run = zerocal("db", "current", "--database-url", database_url, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "no schema" in run.stdout and "run zerocal db upgrade" in run.stdout


def test_without_a_url_the_store_is_zerocal_db_in_the_working_folder(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    doc = _json(zerocal("db", "upgrade", "--json", cwd=tmp_path))
    assert doc["database_url"] == f"sqlite:///{tmp_path / 'zerocal.db'}"
    assert [p.name for p in tmp_path.iterdir()] == ["zerocal.db"]


def test_the_environment_names_the_store_when_the_option_does_not(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_VAR, f"sqlite:///{tmp_path / 'env.db'}")
    assert _json(zerocal("db", "upgrade", "--json", cwd=tmp_path))["upgraded"]
    assert [p.name for p in tmp_path.iterdir()] == ["env.db"]


def test_the_url_comes_from_option_then_environment_then_config_then_the_file(tmp_path):
    env = {ENV_VAR: "sqlite:///env.db"}
    config = {"store": {"url": "sqlite:///config.db"}}
    assert resolve_database_url("sqlite:///cli.db", env, config) == "sqlite:///cli.db"
    assert resolve_database_url(None, env, config) == "sqlite:///env.db"
    assert resolve_database_url(None, {ENV_VAR: ""}, config) == "sqlite:///config.db"
    assert resolve_database_url(None, {}, {}, cwd=tmp_path) == f"sqlite:///{tmp_path}/zerocal.db"
    with pytest.raises(InputError, match=r"\[store\] url"):
        resolve_database_url(None, {}, {"store": {"url": 5}})
    with pytest.raises(InputError, match=r"\[store\] must be a table"):
        resolve_database_url(None, {}, {"store": "sqlite:///x.db"})


@pytest.mark.parametrize(
    ("url", "shown", "problem"),
    [
        ("nonsense", "nonsense", "not a database URL"),
        ("oracle+cx://u@127.0.0.1/x", "oracle+cx://u@127.0.0.1/x", "unsupported"),
        ("mysql://root@127.0.0.1/zerocal", "mysql://root@127.0.0.1/zerocal", "unsupported"),
        (
            "postgresql+psycopg2://u@127.0.0.1/x",
            "postgresql+psycopg2://u@127.0.0.1/x",
            "unsupported",
        ),
        # Nothing listens on port 1: the connection is refused at once.
        (
            "postgresql+psycopg://me:secret@127.0.0.1:1/x",
            "postgresql+psycopg://me:***@127.0.0.1:1/x",
            "unavailable",
        ),
        (
            "sqlite:////nonexistent-folder/zerocal.db",
            "sqlite:////nonexistent-folder/zerocal.db",
            "unavailable",
        ),
    ],
)
@pytest.mark.parametrize("command", ["upgrade", "current"])
def test_a_bad_or_unreachable_database_exits_10_naming_it(capsys, url, shown, problem, command):
    # In-process for speed; the installed script's own exit status is checked below.
    code = run(["db", command, "--database-url", url, "--json"])
    captured = capsys.readouterr()
    if command == "current" and url.startswith("sqlite"):
        # Looking at an absent SQLite file finds no schema and creates nothing.
        assert code == 0 and json.loads(captured.out)["revision"] is None
        return
    assert code == 10, captured.err
    assert captured.out == ""
    assert captured.err.startswith(f"zerocal db: error: database {shown}")
    assert problem in captured.err and "secret" not in captured.err
    assert captured.err.count("\n") == 1


def test_the_installed_script_exits_10_for_an_unreachable_database(tmp_path):
    url = "postgresql+psycopg://me:secret@127.0.0.1:1/x"
    ran = script("db", "upgrade", "--database-url", url, cwd=tmp_path)
    assert ran.returncode == 10
    line = error_line(ran, "db")
    assert "me:***@127.0.0.1:1/x" in line and "unavailable" in line and "secret" not in line


def test_processes_upgrading_at_once_all_succeed_and_one_migrates(tmp_path, database_url):
    # Without the lock, PostgreSQL fails all but the first to create a table
    # (tried by hand: 2 of 3 runs failed with two processes, 4 of 5 with three).
    argv = [str(EXE), "db", "upgrade", "--database-url", database_url, "--json"]
    processes = [
        subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path
        )
        for _ in range(N_STARTING)
    ]
    outputs = [process.communicate(timeout=GUARD_S) for process in processes]
    for process, (_out, err) in zip(processes, outputs, strict=True):
        assert process.returncode == 0, err
    docs = [json.loads(out) for out, _err in outputs]
    assert sorted(doc["upgraded"] for doc in docs) == [False] * (N_STARTING - 1) + [True]
    assert {doc["revision"] for doc in docs} == {migrate.head()}
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            rows = connection.execute(text("SELECT version_num FROM alembic_version")).all()
        assert [row[0] for row in rows] == [migrate.head()]
        migrate.check(engine)
    finally:
        engine.dispose()


@pytest.mark.parametrize("command", ["upgrade", "current"])
def test_a_file_that_is_not_a_database_exits_10_naming_it(tmp_path, capsys, command):
    path = tmp_path / "cell.toml"
    path.write_text('[robot]\nmodel = "ur5"\n' * 200, encoding="utf-8")
    assert run(["db", command, "--database-url", f"sqlite:///{path}"]) == 10
    err = capsys.readouterr().err
    assert (
        err == f"zerocal db: error: database sqlite:///{path}: not usable: file is not a database\n"
    )
    assert path.read_text(encoding="utf-8").startswith("[robot]")  # left as it was
