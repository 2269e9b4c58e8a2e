"""The service config file: the example parses, defaults hold, bad keys are named."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.config import DEFAULT_RISK, ServiceConfig, ServiceConfigError

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "zerocal.toml"


def test_the_example_config_parses_to_its_documented_values():
    config = ServiceConfig.load(EXAMPLE)
    assert config.store == {"url": "sqlite:///zerocal.db"}
    assert (config.tick_s, config.lease_s, config.log_level) == (60.0, 30.0, "info")
    cell = config.policy("cell1")
    assert (cell.threshold_m, cell.risk, cell.horizon_s) == (0.5e-3, 0.05, 24 * 3600.0)
    assert cell.gates is not None and cell.gates.max_jump_rad == 0.02
    other = config.policy("not-in-the-file")
    assert other.risk == DEFAULT_RISK and other.gates is None
    assert ServiceConfig.load(None) == ServiceConfig()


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
    ],
)
def test_a_bad_config_is_refused_naming_the_file_and_the_key(tmp_path: Path, text: str, words: str):
    path = tmp_path / "zerocal.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ServiceConfigError) as caught:
        ServiceConfig.load(path)
    assert str(path) in str(caught.value) and words in str(caught.value)
