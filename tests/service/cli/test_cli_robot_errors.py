"""``zerocal robot ...`` refusals (bad input exits 2 naming what was wrong, the store 10); help.

Every test runs on its own copy of one small SQLite store (a sim robot
``arm`` and a UR robot ``cell7``, nothing calibrated: no test here needs a
calibration), so the tests are fast and independent of their order.
"""

from __future__ import annotations

import os
import shutil
from datetime import UTC, datetime
from pathlib import Path

import pytest
from sqlalchemy.orm import Session

from service.cli.main import run
from service.store import registry
from service.store.engine import make_engine
from service.store.locks import hold_robot
from tests.service.cli.test_cli_robot import CELL, Cli, Ran, script, strict_json

ZERO = "0,0,0,0,0,0"


@pytest.fixture(autouse=True)
def _no_store_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ZEROCAL_DATABASE_URL", raising=False)


@pytest.fixture(scope="module")
def added_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return a SQLite store with sim robot ``arm`` and UR robot ``cell7`` (version 0 each)."""
    path = tmp_path_factory.mktemp("added") / "store.db"
    url = ["--who", "tester", "--database-url", f"sqlite:///{path}"]
    assert run(["robot", "add", "arm", "--setup", str(CELL), "--driver", "sim", *url]) == 0
    ur = ["--driver", "ur", "--host", "10.9.8.7"]
    assert run(["robot", "add", "cell7", "--setup", str(CELL), *ur, *url]) == 0
    return path


@pytest.fixture
def cli(added_template: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Cli:
    """Return the CLI on this test's own copy of the store."""
    path = tmp_path / "store.db"
    shutil.copyfile(added_template, path)
    return Cli(f"sqlite:///{path}", capsys)


def refused(ran: Ran, *words: str, code: int = 2) -> None:
    """Check ``ran`` exited ``code`` with nothing on stdout and one message naming ``words``."""
    assert ran.code == code, (ran.out, ran.err)
    assert ran.out == ""
    assert "Traceback" not in ran.err
    for word in words:
        assert word in ran.err, f"{word!r} not in {ran.err!r}"


def names(cli: Cli) -> list[str]:
    """Return the names of the robots in the store."""
    return [r["name"] for r in cli("list", "--json").json()["robots"]]


@pytest.mark.parametrize(
    "argv",
    [
        ("show", "ghost"),
        ("check", "ghost"),
        ("calibrate", "ghost"),
        ("force", "ghost", "--reason", "x"),
        ("history", "ghost"),
        ("runs", "ghost"),
        ("versions", "ghost"),
        ("activate", "ghost", "0", "--reason", "x"),
        ("rollback", "ghost", "--reason", "x"),
        ("export", "ghost", "--urdf", "ghost.urdf"),
        ("knock", "ghost", "--delta", ZERO),
    ],
    ids=lambda argv: argv[0],
)
def test_an_unknown_robot_is_named(cli: Cli, argv: tuple[str, ...]) -> None:
    refused(cli(*argv), "robot 'ghost'", "no robot of this name")


def test_a_second_robot_of_the_same_name_is_refused(cli: Cli) -> None:
    again = cli("add", "arm", "--setup", str(CELL), "--driver", "sim")
    refused(again, "robot 'arm'", "already in the store")
    assert names(cli) == ["arm", "cell7"]


@pytest.mark.parametrize(
    ("options", "words"),
    [
        (("--driver", "ur"), ("--host", "needs the controller's address")),
        (("--driver", "sim", "--host", "x"), ("--host", "no controller address")),
        (("--driver", "ur", "--host", "x", "--true-offsets", ZERO), ("--true-offsets",)),
    ],
)
def test_the_driver_and_its_address_must_agree(
    cli: Cli, options: tuple[str, ...], words: tuple[str, ...]
) -> None:
    refused(cli("add", "new", "--setup", str(CELL), *options), *words)
    assert "new" not in names(cli)


def test_only_an_emulated_arm_can_be_knocked(cli: Cli) -> None:
    refused(cli("knock", "cell7", "--delta", ZERO), "robot 'cell7'", "only an emulated arm")


def test_a_knock_of_zero_is_refused(cli: Cli) -> None:
    refused(cli("knock", "arm", "--delta", ZERO), "--delta", "changes nothing")


@pytest.mark.parametrize(
    ("toml", "words"),
    [
        ("[check]\ncontact = 5\n", ("check", "unknown key 'contact'")),
        ('[calibration]\nbudget_s = "long"\n', ("calibration.budget_s", "'long'")),
        ("[check]\ncontacts = 2.5\n", ("check.contacts", "whole number")),
        ("[calibrations]\n", ("unknown table 'calibrations'",)),
        ("[check\n", ("not valid TOML",)),
        ("[gates]\nmax_jump = 0.1\n", ("gates.max_jump",)),
        ('[gates]\nmax_jump_rad = "big"\n', ("gates.max_jump_rad",)),
    ],
)
def test_a_bad_config_file_is_refused_naming_the_key(
    cli: Cli, tmp_path: Path, toml: str, words: tuple[str, ...]
) -> None:
    config = tmp_path / "robot.toml"
    config.write_text(toml, encoding="utf-8")
    added = cli("add", "new", "--setup", str(CELL), "--driver", "sim", "--config", str(config))
    refused(added, str(config), *words)
    assert "new" not in names(cli)


def test_a_good_config_file_is_kept(cli: Cli, tmp_path: Path) -> None:
    config = tmp_path / "robot.toml"
    config.write_text("[check]\ncontacts = 7\n[calibration]\nbudget_s = 900\n", encoding="utf-8")
    added = cli("add", "new", "--setup", str(CELL), "--driver", "sim", "--config", str(config))
    assert added.code == 0, added.err
    settings = cli("show", "new", "--json").json()["config"]
    assert (settings["check"]["contacts"], settings["calibration"]["budget_s"]) == (7, 900.0)


def test_the_gate_settings_of_a_config_file_are_kept(cli: Cli, tmp_path: Path) -> None:
    config = tmp_path / "robot.toml"
    config.write_text("[gates]\nmax_jump_rad = 0.05\n", encoding="utf-8")
    added = cli("add", "new", "--setup", str(CELL), "--driver", "sim", "--config", str(config))
    assert added.code == 0, added.err
    assert cli("show", "new", "--json").json()["config"]["gates"]["max_jump_rad"] == 0.05


def test_activating_an_unknown_version_is_refused(cli: Cli) -> None:
    refused(cli("activate", "arm", "7", "--reason", "x"), "robot 'arm'", "no version 7")
    refused(cli("activate", "arm", "0", "--reason", "x"), "version 0 is already the active one")
    refused(cli("export", "arm", "--version", "7", "--urdf", "x.urdf"), "no version 7")


def test_a_rollback_needs_an_earlier_active_version(cli: Cli) -> None:
    refused(cli("rollback", "arm", "--reason", "x"), "robot 'arm'", "no earlier active version")
    (version_0,) = cli("versions", "arm", "--json").json()
    assert [e["kind"] for e in version_0["events"]] == ["create", "activate"]  # nothing written


def test_a_second_forced_calibration_is_refused_naming_the_planned_run(cli: Cli) -> None:
    first = cli("force", "arm", "--who", "tester", "--reason", "after maintenance", "--json")
    planned = first.json()
    assert (planned["state"], planned["kind"], planned["reason"]) == (
        "planned",
        "calibration",
        "after maintenance",
    )
    second = cli("force", "arm", "--reason", "again")
    refused(second, "robot 'arm'", f"already planned: run {planned['run']}")
    runs = cli("runs", "arm", "--json").json()["runs"]
    assert [r["run"] for r in runs] == [planned["run"]]
    refused(cli("force", "cell7", "--reason", "  "), "--reason", "say why")


@pytest.mark.parametrize(
    "url",
    [
        "postgresql+psycopg://postgres@127.0.0.1:1/none",  # nothing listens on port 1
        "sqlite:////nonexistent-folder/zerocal.db",
        "mysql://x/y",
    ],
)
def test_an_unusable_store_exits_10_naming_the_database(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    ran = Cli(url, capsys)("list")
    refused(ran, "database ", code=10)
    assert ran.err.count("\n") == 1


def test_a_robot_held_by_another_run_is_busy_naming_the_holder(cli: Cli) -> None:
    engine = make_engine(cli.url)
    try:
        with engine.connect() as connection:
            robot_id = registry.robot_row(Session(connection), "arm").id
        clock = lambda: datetime.now(UTC)  # noqa: E731
        with hold_robot(engine, robot_id, robot="arm", clock=clock, holder="the test"):
            refused(cli("check", "arm"), "robot 'arm'", "the test", code=11)
            refused(cli("calibrate", "arm", "--reason", "x"), "the test", code=11)
            lock = cli("show", "arm", "--json").json()["lock"]
            assert lock["holder"].startswith("the test") and lock["run"] is None
            shown = cli("show", "arm").out
            assert "lock: the test: pid " in shown and ", run " not in shown
            assert cli("runs", "arm", "--json").json()["runs"] == []  # nothing started
    finally:
        engine.dispose()
    assert cli("show", "arm", "--json").json()["lock"] is None


def test_export_needs_a_file(cli: Cli, tmp_path: Path) -> None:
    refused(cli("export", "arm"), "give at least one of --urdf FILE, --json FILE, --ur-calibration")
    same = tmp_path / "out"
    refused(cli("export", "arm", "--urdf", str(same), "--json", str(same)), "--urdf/--json")
    refused(
        cli("export", "arm", "--json", str(same), "--ur-calibration", str(same)),
        "--json/--ur-calibration",
    )
    assert not same.exists()


@pytest.mark.parametrize("argv", [("history", "arm"), ("runs", "arm"), ("versions", "arm")])
def test_json_and_csv_together_are_a_usage_error(cli: Cli, argv: tuple[str, ...]) -> None:
    refused(cli(*argv, "--json", "--csv"), "--csv: not allowed with argument --json")


@pytest.mark.parametrize("option", ["--since", "--until"])
def test_history_refuses_a_time_without_a_zone(cli: Cli, option: str) -> None:
    ran = cli("history", "arm", option, "2026-12-15T10:00:00")
    refused(ran, option, "'2026-12-15T10:00:00' has no time zone", "2026-12-15T10:00:00Z")


@pytest.mark.parametrize("since", ["2026-12-15", "2026-12-15Z", "2026-12-15+01:00"])
def test_history_refuses_a_date_alone(cli: Cli, since: str) -> None:
    # Python 3.11 reads "2026-12-15+01:00" as 01:00 without a zone: the zone would be lost.
    refused(cli("history", "arm", "--since", since), "a date alone", "2026-12-15T00:00:00Z")


def test_history_takes_a_lower_case_z_and_a_space_for_the_t(cli: Cli) -> None:
    for since in ("2026-12-15T10:30:00z", "2026-12-15 10:30:00+00:00"):
        doc = cli("history", "arm", "--since", since, "--json").json()
        assert doc["since"] == "2026-12-15T10:30:00+00:00"


@pytest.mark.parametrize(
    ("every", "words"),
    [
        ("0s", ("more than 0 s",)),
        ("abc", ("expected a whole number and a unit",)),
        ("400d", ("at most 366 days",)),
    ],
)
def test_history_refuses_a_bad_interval(cli: Cli, every: str, words: tuple[str, ...]) -> None:
    refused(cli("history", "arm", "--every", every), "--every", f"'{every}'", *words)


def test_history_refuses_an_empty_range(cli: Cli) -> None:
    window = ("--since", "2026-12-15T11:00:00Z", "--until", "2026-12-15T10:00:00+00:00")
    refused(cli("history", "arm", *window), "--until", "is not after --since")


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (("knock", "arm", "--delta", "0,0,0"), ("--delta", "need 6")),
        (("knock", "arm", "--delta", "0,0,0,0,0,4"), ("--delta", "within +-pi")),
        (("check", "arm", "-n", "0"), ("--count", "must be 1 to 50")),
        (("calibrate", "arm", "--budget", "1"), ("--budget", "outside the plausible range")),
        (("runs", "arm", "--limit", "x"), ("--limit", "not an integer")),
        (("activate", "arm", "-1", "--reason", "x"), ("VERSION",)),
        (("add", "x", "--setup", str(CELL), "--driver", "abb"), ("--driver", "invalid choice")),
        (("force", "arm"), ("--reason",)),
    ],
)
def test_bad_options_are_usage_errors_naming_the_option(
    cli: Cli, argv: tuple[str, ...], words: tuple[str, ...]
) -> None:
    refused(cli(*argv), *words)


def test_a_missing_setup_file_is_named(cli: Cli, tmp_path: Path) -> None:
    missing = tmp_path / "missing.toml"
    refused(cli("add", "new", "--setup", str(missing), "--driver", "sim"), str(missing))


def test_refusals_leave_stdout_empty_with_json_too(cli: Cli) -> None:
    ran = cli("show", "ghost", "--json")
    refused(ran, "robot 'ghost'")
    ok = cli("show", "arm", "--json")
    assert strict_json(ok.out)["name"] == "arm"


def test_the_script_exits_10_without_a_traceback_when_the_store_is_unreachable(
    tmp_path: Path,
) -> None:
    env = {**os.environ, "ZEROCAL_DATABASE_URL": "postgresql+psycopg://postgres@127.0.0.1:1/none"}
    listed = script("list", "--json", env=env)
    assert (listed.returncode, listed.stdout) == (10, "")
    assert listed.stderr.startswith("zerocal robot: error: database postgresql+psycopg://")
    assert "Traceback" not in listed.stderr and listed.stderr.count("\n") == 1


# The grammar: every subcommand's help ---------------------------------------------------

OPTIONS = {
    "add": ["--setup", "--driver", "--host", "--config", "--prior-offsets", "--true-offsets"],
    "list": [],
    "show": [],
    "check": ["-n", "--count", "--who"],
    "calibrate": ["--reason", "--budget", "--who"],
    "force": ["--reason", "--who"],
    "history": ["--since", "--until", "--every", "--csv"],
    "runs": ["--limit", "--csv"],
    "versions": ["--csv"],
    "activate": ["VERSION", "--reason", "--who"],
    "rollback": ["--reason", "--who"],
    "export": ["--version", "--urdf", "--json FILE", "--ur-calibration FILE"],
    "knock": ["--delta"],
}


@pytest.mark.parametrize("subcommand", sorted(OPTIONS))
def test_every_subcommand_help_shows_its_options(
    subcommand: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stopped:
        run(["robot", subcommand, "--help"])
    assert stopped.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: zerocal robot {subcommand} ")
    for option in [*OPTIONS[subcommand], "--database-url", "--json"]:
        assert option in out, f"{option} not in the help of robot {subcommand}"
    assert "NAME" in out or subcommand == "list"
