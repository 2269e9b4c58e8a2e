"""``zerocal robot plan`` and ``zerocal robot jobs`` through the command line (SQLite)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from service.cli.main import run
from tests.support.cells import EXAMPLE

PLAN = {
    "robot": "cell1",
    "horizon": {"start": "2026-12-15T06:00:00Z", "end": "2026-12-15T14:00:00Z"},
    "jobs": [
        {"id": "J1", "start": "2026-12-15T06:00:00Z", "end": "2026-12-15T06:45:00Z"},
        {"id": "J2", "start": "2026-12-15T07:00:00Z", "end": "2026-12-15T09:00:00Z"},
    ],
}


@pytest.fixture
def url(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> list[str]:
    monkeypatch.delenv("ZEROCAL_DATABASE_URL", raising=False)
    common = ["--database-url", f"sqlite:///{tmp_path / 'z.db'}"]
    assert run(["robot", "add", "cell1", "--setup", str(EXAMPLE), "--driver", "sim", *common]) == 0
    return common


def _plan_file(tmp_path: Path, doc: dict) -> str:
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return str(path)


def test_a_plan_is_stored_and_its_jobs_listed(url, tmp_path: Path, capsys):
    capsys.readouterr()
    assert run(["robot", "plan", "cell1", _plan_file(tmp_path, PLAN), "--json", *url]) == 0
    stored = json.loads(capsys.readouterr().out)
    assert len(stored["windows"]) == 2  # 06:45-07:00 and 09:00-14:00
    assert run(["robot", "jobs", "cell1", "--json", *url]) == 0
    jobs = json.loads(capsys.readouterr().out)["jobs"]
    assert [j["job"] for j in jobs] == ["J1", "J2"]
    assert run(["robot", "jobs", "cell1", "--suspect", "--csv", *url]) == 0
    assert capsys.readouterr().out.splitlines() == ["job,start,end,version,error_bound_m,suspect"]


def test_a_plan_with_a_naive_time_is_refused_naming_the_job(url, tmp_path: Path, capsys):
    bad = json.loads(json.dumps(PLAN))
    bad["jobs"][1]["start"] = "2026-12-15T07:00:00"
    capsys.readouterr()
    assert run(["robot", "plan", "cell1", _plan_file(tmp_path, bad), *url]) == 2
    err = capsys.readouterr().err
    assert "J2" in err and "zone" in err
    assert run(["robot", "jobs", "cell1", "--json", *url]) == 0
    assert json.loads(capsys.readouterr().out)["jobs"] == []  # nothing stored
