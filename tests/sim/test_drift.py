"""Drifting true offsets: reproducible, order-free, the documented shapes."""

from __future__ import annotations

import numpy as np
import pytest

from sim.drift import DriftConfig, Knock, constant, offsets_at, random_knocks

INITIAL = (0.004, -0.003, 0.005, -0.002, 0.003, -0.004)


def test_constant_drift_holds():
    config = constant(np.array(INITIAL))
    assert np.array_equal(offsets_at(config, 1e6), INITIAL)
    assert offsets_at(config, np.array([0.0, 1.0])).shape == (2, 6)


def test_thermal_warm_up_approaches_its_plateau():
    plateau = (1e-3, 0.0, -5e-4, 0.0, 0.0, 2e-4)
    config = DriftConfig(
        initial=INITIAL, thermal_plateau=plateau, thermal_time_constant=600.0, warmup_start=100.0
    )
    assert np.array_equal(offsets_at(config, 50.0), INITIAL)
    at_tau = offsets_at(config, 700.0) - INITIAL
    assert np.allclose(at_tau, np.array(plateau) * (1 - np.exp(-1)), atol=1e-15)
    assert np.allclose(offsets_at(config, 1e5) - INITIAL, plateau, atol=1e-15)


def test_knocks_are_steps_at_their_time():
    knock = Knock(time=30.0, delta=(0.0, 2e-3, 0.0, 0.0, 0.0, 0.0))
    config = DriftConfig(initial=INITIAL, knocks=(knock,))
    assert np.array_equal(offsets_at(config, 29.999), INITIAL)
    assert offsets_at(config, 30.0)[1] == pytest.approx(INITIAL[1] + 2e-3)


def test_random_walk_is_reproducible_and_independent_of_query_order():
    config = DriftConfig(walk_std=1e-6, seed=5)
    times = np.array([7200.0, 10.0, 3e5, 125.5])
    together = offsets_at(config, times)
    alone = np.array([offsets_at(DriftConfig(walk_std=1e-6, seed=5), t) for t in times[::-1]])
    assert np.array_equal(together, alone[::-1])
    assert not np.array_equal(offsets_at(DriftConfig(walk_std=1e-6, seed=6), 7200.0), together[0])


def test_random_walk_spreads_as_its_intensity_says():
    # Var(w(t)) = walk_std^2 t: over 400 seeds the spread at t = 1 day matches
    # within the sampling error of a std estimate (about 1/sqrt(2 n) = 3.5 %, x3).
    t, std = 86400.0, 1e-7
    values = np.array([offsets_at(DriftConfig(walk_std=std, seed=s), t) for s in range(400)])
    assert values.std() == pytest.approx(std * np.sqrt(t), rel=0.11)
    assert abs(values.mean()) < 4 * std * np.sqrt(t / values.size)


def test_walk_is_continuous_between_grid_points():
    config = DriftConfig(walk_std=1e-6, walk_interval=60.0, seed=1)
    t = np.linspace(0.0, 600.0, 6001)
    jumps = np.abs(np.diff(offsets_at(config, t), axis=0))
    assert jumps.max() < 1e-6 * np.sqrt(60.0) * 5 / 600  # linear inside each cell


def test_random_knocks_are_seeded():
    a = random_knocks(np.random.default_rng(3), 1e5, 1e-4, 1e-3)
    b = random_knocks(np.random.default_rng(3), 1e5, 1e-4, 1e-3)
    assert a == b and len(a) > 0
    assert all(0 <= k.time <= 1e5 for k in a)


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="6 values"):
        DriftConfig(initial=(0.0, 0.0))
    with pytest.raises(ValueError, match="positive"):
        DriftConfig(thermal_time_constant=0.0)
    with pytest.raises(ValueError, match="non-negative"):
        DriftConfig(walk_std=-1.0)
    with pytest.raises(ValueError, match="6 values"):
        Knock(1.0, (0.0,))
    with pytest.raises(ValueError, match="finite"):
        offsets_at(DriftConfig(), np.nan)
