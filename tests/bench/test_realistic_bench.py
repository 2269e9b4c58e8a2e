"""bench/realistic.py and bench/figaroh_compare.py: a smoke test of their functions.

One short row on the ideal cell (20 designed contacts): every figure is
finite, and the floor (offsets refitted with the true arm, which on the ideal
cell is the nominal one) equals the offsets-only solve. The realistic row with
exact links weighs every solve with the example's own ``[noise]``. FIGAROH is
not a dependency: its script without it says how to get it and exits 2.
"""

from __future__ import annotations

import importlib.util
import math

import pytest

from bench import figaroh_compare, realistic
from calibration.identify.noise import NoiseModel
from calibration.io.setup import load_setup
from service.commands.cell import EMULATED_NOISE


@pytest.fixture(scope="module")
def ideal_seed():
    return realistic.run(realistic.ROWS["ideal"], seed=0, contacts=20)


def test_a_short_ideal_row_gives_finite_figures_and_its_floor_is_the_offsets_solve(ideal_seed):
    f = ideal_seed
    errors = (f.offsets_vol, f.offsets_task, f.auto_vol, f.auto_task, f.floor_vol, f.floor_task)
    assert all(math.isfinite(x) and 0 < x < 1e-3 for x in errors)
    assert f.before > 1e-3  # the hidden offsets move the TCP by millimetres
    assert f.floor_vol == pytest.approx(f.offsets_vol, rel=1e-6)
    assert f.floor_task == pytest.approx(f.offsets_task, rel=1e-6)
    assert f.contacts + f.failed == 20
    assert not f.fallback


def test_the_summary_and_the_targets_name_the_row_and_judge_it(ideal_seed):
    row = realistic.ROWS["ideal"]
    assert realistic.summary_line(row, [ideal_seed]).startswith("ideal")
    targets = realistic.targets_line(row, [ideal_seed])
    assert targets is not None and "TCP <= 0.008 mm: " in targets
    assert "level offsets: " in targets and "prediction within 0.5-2x: " in targets
    no_targets = realistic.Row(name="key:x", path=row.path, contacts=20)
    assert realistic.targets_line(no_targets, [ideal_seed]) is None


def test_each_realistic_key_that_the_ideal_cell_lacks_is_a_row():
    names = set(realistic._key_rows())
    assert {"key:sensing_rate", "key:force_noise", "key:joint_compliance"} <= names
    assert "key:link_errors" in names
    assert "key:encoder_noise" not in names  # the ideal cell's value already


def test_the_realistic_exact_row_solves_with_the_examples_own_noise(monkeypatch):
    declared = load_setup(realistic.REALISTIC).noise
    assert declared is not None  # examples/cell_realistic.toml declares [noise]
    expected = NoiseModel(q_std=declared.q_std, p_std=declared.p_std)
    assert expected != EMULATED_NOISE
    seen = []

    def recording(*args, **kwargs):
        seen.append(kwargs["noise"])
        return realistic_solve(*args, **kwargs)

    realistic_solve = realistic.solve_model
    monkeypatch.setattr(realistic, "solve_model", recording)
    f = realistic.run(realistic.ROWS["realistic-exact"], seed=0, contacts=20)
    assert len(seen) == 3  # offsets, auto, the floor
    assert all(noise == expected for noise in seen)
    assert not f.fallback
    assert "cell_realistic.toml q_std 1e-05 rad, p_std 2e-05 m (its [noise])" in (
        realistic.noise_line([realistic.ROWS["realistic-exact"]])
    )


def test_the_figaroh_script_without_figaroh_says_how_to_get_it_and_exits_2(monkeypatch, capsys):
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(SystemExit) as stop:
        figaroh_compare.ensure_figaroh(install=False)
    assert stop.value.code == 2
    assert "pip install figaroh" in capsys.readouterr().err
