"""The setup's [noise] table: the contacts' noise a solve of the cell is weighed with."""

from __future__ import annotations

import pytest

from calibration.errors import SetupError
from calibration.io.setup import ContactNoise, ModelPrior, load_setup, parse_setup
from tests.support.cells import EXAMPLES, TILTED_OFF_AXIS, setup_from_text


def test_a_declared_noise_is_read_and_an_absent_one_is_none():
    assert setup_from_text(TILTED_OFF_AXIS).noise is None
    noisy = setup_from_text(TILTED_OFF_AXIS + "\n[noise]\nq_std = 1e-5\np_std = 2e-5\n")
    assert noisy.noise == ContactNoise(q_std=1e-5, p_std=2e-5)
    assert load_setup(EXAMPLES / "cell_realistic.toml").noise == ContactNoise(
        q_std=1e-5, p_std=2e-5
    )


@pytest.mark.parametrize(
    ("table", "words"),
    [
        ("q_std = 1e-5\n", "noise.p_std is missing [m] (0 if absent)"),
        ("q_std = 1e-5\np_std = -1e-6\n", "noise.p_std must be in [0, 0.01] m"),
        ("q_std = 0.5\np_std = 1e-6\n", "noise.q_std must be in [0, 0.01] rad"),
        ("q_std = 0\np_std = 0\n", "[noise] needs q_std or p_std above 0"),
        ("q_std = 1e-5\np_std = 1e-5\nr_std = 1\n", "r_std"),
        ('q_std = "small"\np_std = 1e-5\n', "noise.q_std must be a number"),
    ],
)
def test_a_bad_noise_table_is_refused_naming_the_key_and_line(tmp_path, table, words):
    path = tmp_path / "cell.toml"
    path.write_text(TILTED_OFF_AXIS + "\n[noise]\n" + table, encoding="utf-8")
    with pytest.raises(SetupError) as caught:
        load_setup(path)
    assert words in str(caught.value) and str(path) in str(caught.value)
    with pytest.raises(SetupError):
        parse_setup({"noise": 1})  # not a table (and nothing else): refused, never ignored


def test_a_stated_prior_is_read_and_used_by_the_solve_and_bad_ones_are_refused(tmp_path):
    """[prior]: how far this arm may be from its table, per class; the defaults elsewhere."""
    from calibration.identify.levels import Prior

    stated = setup_from_text(TILTED_OFF_AXIS + "\n[prior]\ntranslation_m = 1e-3\n")
    assert stated.prior == ModelPrior(translation_m=1e-3)
    prior = Prior.of_setup(stated)
    assert prior.translation_m == 1e-3 and prior.rotation_rad == Prior().rotation_rad
    assert Prior.of_setup(setup_from_text(TILTED_OFF_AXIS)) == Prior()
    for table, words in (
        ("translation_m = 0.5\n", "prior.translation_m must be in (0, 0.01]"),
        ("rotation_rad = 0\n", "prior.rotation_rad must be in (0, 0.1]"),
        ("lengths_m = 1e-4\n", "lengths_m"),
    ):
        path = tmp_path / "cell.toml"
        path.write_text(TILTED_OFF_AXIS + "\n[prior]\n" + table, encoding="utf-8")
        with pytest.raises(SetupError, match=words.replace("(", r"\(").replace(")", r"\)")):
            load_setup(path)
