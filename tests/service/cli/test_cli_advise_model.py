"""``zerocal advise --model LEVEL``: the model level's advice in the text and the JSON."""

from __future__ import annotations

import json

import pytest

from calibration.identify.levels import LEVELS
from service.cli.files import ADVISE_LEVELS
from service.cli.main import run
from tests.support.cells import EXAMPLES

THREE_PLATES = EXAMPLES / "cell_three_plates.toml"


def test_the_command_line_offers_the_levels_of_the_identification():
    assert ADVISE_LEVELS == LEVELS


def test_advise_json_says_a_gauge_would_identify_the_scale_of_three_plates(capsys):
    assert run(["advise", str(THREE_PLATES), "--json"]) == 0
    advice = json.loads(capsys.readouterr().out)
    assert advice["identifiable"] == [True] * 6  # the offsets' advice stays
    model = advice["model"]
    assert model["level"] == "geometric"
    assert model["noise"] == {"q_std_rad": 1e-5, "p_std_m": 2e-5}  # the setup's [noise]
    assert (model["parameters"], model["identified"], model["contacts"]) == (42, 26, 60)
    assert [p["contacts"] for p in model["predicted"]] == [30, 60, 120]
    for p in model["predicted"]:
        assert 0 < p["chosen_tcp_m"] <= p["chosen_tcp_max_m"]
        assert p["random_tcp_m"] is None or p["chosen_tcp_m"] < p["random_tcp_m"]
    (scale,) = model["motions"]
    assert scale["name"].startswith("the arm's scale") and scale["seen"] is False
    (gauge,) = model["suggestions"]
    assert gauge["change"].startswith("a known distance (a step gauge of 150 mm, std 2 um")
    assert gauge["identified"] == 27
    assert "would identify the arm's scale" in gauge["gains"]
    # With this cell's 20 um contacts the gauge's faces fix the scale to about
    # 1e-4: 0.28 -> 0.19 mm (with 5 um contacts it was 0.26 -> 0.09).
    assert gauge["tcp_error_m"] < 0.8 * model["tcp_error_predicted_m"]
    classes = {c["class"]: c for c in model["classes"]}
    assert classes["joint offsets"]["held_by_prior"] == []
    assert all(len(c["prior_std"]) == len(c["held_by_prior"]) for c in model["classes"])


def test_advise_text_for_the_offsets_level_with_the_noise_given(tmp_path, capsys):
    setup = tmp_path / "cell.toml"
    setup.write_text(THREE_PLATES.read_text(encoding="utf-8").split("# The emulated cell")[0])
    code = run(
        ["advise", str(setup), "--model", "offsets", "--q-noise", "2e-5", "--p-noise", "1e-5"]
    )
    assert code == 0
    printed = capsys.readouterr().out
    assert "identifiable offsets: joints 1, 2, 3, 4, 5, 6" in printed
    # Given noise levels are uniform half-widths: std = half-width / sqrt 3.
    assert "model offsets (contacts of 1.15e-05 rad and 0.00577 mm std)" in printed
    assert "60 chosen contacts identify 6 of its 6 parameters" in printed
    assert "  joint offsets: all 6 identified" in printed
    assert "what would help the offsets model (60 chosen contacts; now 6 identified" in printed
    assert "a known distance (a step gauge of 150 mm" in printed
    with pytest.raises(SystemExit) as refused:
        run(["advise", str(setup), "--model", "elastic"])
    assert refused.value.code == 2
    assert "--model: invalid choice: 'elastic'" in capsys.readouterr().err


def test_the_model_advice_takes_the_noise_the_setup_declares():
    """examples/cell_three_plates.toml declares its controller's [noise]: advise weighs with it."""
    from service.commands.files import advise_file
    from tests.support.cells import EXAMPLES

    advice = advise_file(EXAMPLES / "cell_three_plates.toml", model="geometric")
    assert advice.model is not None
    assert (advice.model.noise.q_std, advice.model.noise.p_std) == (1e-5, 2e-5)
