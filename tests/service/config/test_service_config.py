"""The service config file: the example parses, defaults hold, bad keys are named."""

from __future__ import annotations

from pathlib import Path

import pytest

from monitors.knock_hazard import DEFAULT_PRIOR
from service.config.defaults import DEFAULT_BUDGET_RISK
from service.config.settings import DEFAULT_RISK, ServiceConfig, ServiceConfigError
from tests.support.paths import ROOT

EXAMPLE = ROOT / "examples" / "zerocal.toml"


def test_the_example_config_parses_to_its_documented_values():
    config = ServiceConfig.load(EXAMPLE)
    assert config.store == {"url": "sqlite:///zerocal.db"}
    assert (config.tick_s, config.lease_s, config.log_level) == (60.0, 30.0, "info")
    cell = config.policy("cell1")
    assert (cell.threshold_m, cell.risk, cell.horizon_s) == (0.5e-3, 0.05, 24 * 3600.0)
    assert cell.gates is not None and cell.gates.max_jump_rad == 0.02
    assert cell.knock_prior == DEFAULT_PRIOR  # the documented default, 40 h
    assert cell.budget_share is None  # commented out in the example: no budget
    other = config.policy("not-in-the-file")
    assert other.risk == DEFAULT_RISK and other.gates is None and other.budget_share is None
    doc = {
        "robots": {"a": {"budget_percent": 2.5}, "b": {"budget_percent": 1, "budget_cap_min": 5}}
    }
    capped = ServiceConfig.from_dict(doc, "x.toml")
    assert (capped.policy("a").budget_share, capped.policy("a").budget_cap_s) == (0.025, None)
    assert (capped.policy("b").budget_share, capped.policy("b").budget_cap_s) == (0.01, 300.0)
    assert capped.policy("a").budget_risk == DEFAULT_BUDGET_RISK == 0.5
    raised = {"robots": {"a": {"budget_percent": 2, "risk": 0.1, "budget_risk": 0.3}}}
    assert ServiceConfig.from_dict(raised, "x.toml").policy("a").budget_risk == 0.3
    assert ServiceConfig.load(None) == ServiceConfig()
    assert (config.api.host, config.api.port, config.api.tls_cert) == ("127.0.0.1", 8470, None)
    assert config.api.max_body_bytes == 1024 * 1024
    assert config.opcua.endpoint == "opc.tcp://127.0.0.1:4840/zerocal/"
    assert config.opcua.anonymous == "read"


def test_tls_takes_both_files(tmp_path: Path):
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    cert.write_text("x", encoding="utf-8")
    key.write_text("y", encoding="utf-8")
    doc = {"api": {"tls_cert": str(cert), "tls_key": str(key), "port": 0}}
    api = ServiceConfig.from_dict(doc, "zerocal.toml").api
    assert (api.tls_cert, api.tls_key, api.port) == (cert, key, 0)
    with pytest.raises(ServiceConfigError, match="go together"):
        ServiceConfig.from_dict({"api": {"tls_cert": str(cert)}}, "zerocal.toml")
    with pytest.raises(ServiceConfigError, match=r"api\.tls_key: no file"):
        ServiceConfig.from_dict(
            {"api": {"tls_cert": str(cert), "tls_key": str(tmp_path / "none")}}, "zerocal.toml"
        )


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[servise]\n", "unknown key servise"),
        ("[service]\ntick = 5\n", "unknown key service.tick"),
        ("[service]\ntick_s = 0\n", "service.tick_s must be in"),
        ('[service]\nlog_level = "loud"\n', "service.log_level must be one of"),
        ("[robots.a]\nrisk = 2\n", "robots.a.risk must be in"),
        ('[robots.a]\nthreshold_mm = "x"\n', "robots.a.threshold_mm must be a number"),
        ("[robots.a.gates]\nmax_jump = 1\n", "robots.a.gates.max_jump"),
        ("[robots]\na = 3\n", "robots.a must be a table"),
        ("[store\n", "not valid TOML"),
        ("[api]\nport = 70000\n", "api.port must be an integer in [0, 65535]"),
        ("[opcua]\nport = 0\n", "opcua.port must be an integer in [1, 65535]"),
        ('[opcua]\nanonymous = "write"\n', "opcua.anonymous must be one of"),
        ('[opcua]\ncertificate = "/no/such.pem"\n', "opcua.certificate: no file"),
        ("[opcua]\nrefresh_s = 0\n", "opcua.refresh_s must be in"),
        ('[api]\nhost = "a b"\n', "api.host must be a host name"),
        ('[api]\nenabled = "yes"\n', "api.enabled must be true or false"),
        ("[api]\nmax_body_kb = 0\n", "api.max_body_kb must be in"),
        ("[api]\nbind = 1\n", "unknown key api.bind"),
        ("[robots.a]\nknock_every_h = 0\n", "robots.a.knock_every_h must be in"),
        ("[robots.a]\nbudget_percent = 0\n", "robots.a.budget_percent must be in"),
        ('[robots.a]\nbudget_percent = "lots"\n', "robots.a.budget_percent must be a"),
        ("[robots.a]\nbudget_cap_min = 10\n", "robots.a.budget_cap_min needs budget_percent"),
        ("[robots.a]\nbudget_risk = 0.3\n", "robots.a.budget_risk needs budget_percent"),
        (
            "[robots.a]\nbudget_percent = 2\nrisk = 0.2\nbudget_risk = 0.1\n",
            "robots.a.budget_risk (0.1) must not be below the risk (0.2)",
        ),
        ("[robots.a]\nbudget_percent = 2\nbudget_risk = 1\n", "robots.a.budget_risk must be in"),
    ],
)
def test_a_bad_config_is_refused_naming_the_file_and_the_key(tmp_path: Path, text: str, words: str):
    path = tmp_path / "zerocal.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ServiceConfigError) as caught:
        ServiceConfig.load(path)
    assert str(path) in str(caught.value) and words in str(caught.value)


def test_the_apis_tls_paths_start_at_the_config_files_folder(tmp_path):
    """As the [opcua] table's: a config and its certificates move together."""
    folder = tmp_path / "etc"
    folder.mkdir()
    (folder / "cert.pem").write_text("x", encoding="utf-8")
    (folder / "key.pem").write_text("x", encoding="utf-8")
    path = folder / "zerocal.toml"
    path.write_text('[api]\ntls_cert = "cert.pem"\ntls_key = "key.pem"\n', encoding="utf-8")
    api = ServiceConfig.load(path).api
    assert (api.tls_cert, api.tls_key) == (folder / "cert.pem", folder / "key.pem")
