"""The drift filter: its process model, measurements, knocks, events, restart and state."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.design.sampler import sample_contact_poses
from calibration.errors import InputError
from calibration.io.samples import ContactSamples
from calibration.models.kinematics import tcp_positions
from monitors.drift import DEFAULT_WALK_STD, KNOCK_STD, DriftFilter, DriftModel
from monitors.measurement import Measurement, check_measurement
from monitors.noise_learning import transition
from sim.drift import DriftConfig, Knock, offsets_at
from tests.support.drift_synthetic import NOISE, T0, SyntheticChecks, at

ALL = np.ones(6, dtype=bool)
VERSION_COV = np.eye(6) * (1e-4) ** 2


@pytest.mark.parametrize("short", [3600.0, 1.0])
def test_one_long_step_equals_many_short_ones(short):
    """Irregular checks: ten short steps give the mean and covariance of one ten times longer.

    The 1 s steps use the small-step series of the rate's noise, the 10 s step
    the closed form: both agree.
    """
    f10, q10, _ = transition(10 * short, 3600.0, 1e-18, 4e-12, ALL)
    f1, q1, _ = transition(short, 3600.0, 1e-18, 4e-12, ALL)
    f, q = np.eye(12), np.zeros((12, 12))
    for _ in range(10):
        f, q = f1 @ f, f1 @ q @ f1.T + q1
    np.testing.assert_allclose(f, f10, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(q, q10, rtol=1e-8, atol=1e-30)
    rate_part = q10 - np.diag([4e-12 * 10 * short] * 6 + [0.0] * 6)
    assert rate_part[0, 0] > 0  # the rate's own noise is in it, not lost to rounding


def test_the_rate_state_follows_the_emulators_warm_up():
    """A rate plateau / tau at start carries the error along plateau (1 - exp(-t / tau))."""
    plateau = np.array([0.0, 4e-4, -3e-4, 2e-4, 0.0, 0.0])
    drift = DriftConfig(thermal_plateau=tuple(plateau))
    filt = DriftFilter(ALL, T0)
    filt.x_[6:] = plateau / drift.thermal_time_constant
    for seconds in (600.0, 3600.0, 4 * 3600.0):
        mean, _ = filt.predicted(at(seconds))
        np.testing.assert_allclose(mean[:6], offsets_at(drift, seconds), rtol=1e-9, atol=1e-15)


def test_walk_variance_grows_linearly_with_time():
    """Without a rate, the offset variance grows by walk_std^2 per second, per joint."""
    filt = DriftFilter(ALL, T0, model=DriftModel(rate_std=1e-15), covariance=VERSION_COV)
    _, p = filt.predicted(at(86400.0))
    expected = VERSION_COV[0, 0] + DEFAULT_WALK_STD**2 * 86400.0
    np.testing.assert_allclose(np.diag(p)[:6], expected, rtol=1e-6)


def test_contact_residuals_are_linear_in_the_offset_error(three_plates):
    """Exact contacts at the true offsets: residual under the active = -row . (true - active)."""
    rng = np.random.default_rng(4)
    poses = sample_contact_poses(three_plates, 12, rng)
    true = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
    error = rng.normal(0.0, 2e-5, 6)  # second order: |error|^2 x 1 m of reach < 2e-9 m
    samples = ContactSamples(plate_index=poses.plate_index, q_read=poses.q - true)
    m = check_measurement(three_plates, samples, true - error, NOISE)
    np.testing.assert_allclose(m.residuals, -m.rows @ error, rtol=0, atol=2e-9)
    assert np.all(m.variances >= NOISE.p_std**2)
    # And the rows are the derivative of the TCP's height: a finite difference.
    tcp = tcp_positions(three_plates.robot, poses.q[:1], three_plates.probe.tcp_in_flange)
    step = np.zeros(6)
    step[2] = 1e-7
    moved = tcp_positions(three_plates.robot, poses.q[:1] + step, three_plates.probe.tcp_in_flange)
    normal = np.asarray(three_plates.plates[poses.plate_index[0]].normal)
    assert (moved - tcp)[0] @ normal / 1e-7 == pytest.approx(m.rows[0, 2], rel=1e-5)


def test_unidentifiable_offsets_are_never_moved(three_plates):
    """A joint the setup cannot identify keeps zero error and zero variance: not monitored."""
    mask = np.array([False, True, True, True, True, True])
    drift = DriftConfig(walk_std=2e-6, seed=3)
    checks = SyntheticChecks(three_plates, drift, np.random.default_rng(3))
    filt = DriftFilter(mask, T0, covariance=VERSION_COV)
    for k in range(1, 6):
        filt.update_contacts(at(1800.0 * k), checks.check(1800.0 * k, np.zeros(6)))
    assert filt.x_[0] == 0.0 and filt.x_[6] == 0.0
    assert not filt.P_[0].any() and not filt.P_[:, 6].any()
    assert filt.P_[1, 1] > 0


def test_a_knock_is_flagged_at_the_first_check_after_it(three_plates):
    """A 5 mrad knock of the elbow between two half-hourly checks (synthetic contacts)."""
    knock_at = 5 * 1800.0 + 600.0
    drift = DriftConfig(
        walk_std=2e-6, knocks=(Knock(knock_at, (0.0, 0.0, 0.005, 0.0, 0.0, 0.0)),), seed=8
    )
    checks = SyntheticChecks(three_plates, drift, np.random.default_rng(8))
    filt = DriftFilter(ALL, T0, covariance=VERSION_COV)
    flagged = []
    for k in range(1, 13):
        result = filt.update_contacts(at(1800.0 * k), checks.check(1800.0 * k, np.zeros(6)))
        flagged.append(result.knock_suspected)
        if result.knock_suspected:
            assert result.request == "calibration" and result.nis > result.limit
    assert flagged == [False] * 5 + [True] + [False] * 6, flagged
    # After the widened update the filter holds the knock.
    mean, cov = filt.offset_error()
    assert abs(mean[2] - offsets_at(drift, 1800.0 * 12)[2]) < 3 * np.sqrt(cov[2, 2])


def test_events_request_and_widen():
    filt = DriftFilter(ALL, T0, covariance=VERSION_COV)
    before = filt.P_.copy()
    stop = filt.event(at(10.0), "protective_stop")
    assert stop.request == "check"
    collision = filt.event(at(20.0), "collision")
    assert collision.request == "calibration"
    assert filt.P_[0, 0] == pytest.approx(before[0, 0] + KNOCK_STD**2, rel=1e-3)
    assert filt.event(at(30.0), "joint_replaced").request == "calibration"
    filt.P_[6, 6] = 0.0
    offsets = filt.predicted(at(40.0))[1][0, 0]
    assert filt.event(at(40.0), "power_cycle").request == "check"
    assert filt.P_[6, 6] == pytest.approx(DriftModel().rate_std ** 2)
    plateau = DriftModel().rate_std * DriftModel().rate_time_constant  # the arm cools: 1 mrad
    assert filt.P_[0, 0] == pytest.approx(offsets + plateau**2, rel=1e-9)
    with pytest.raises(InputError, match="unknown event 'earthquake'"):
        filt.event(at(50.0), "earthquake")


def test_restart_starts_from_the_versions_covariance():
    filt = DriftFilter(ALL, T0, covariance=VERSION_COV)
    filt.x_[:] = 1e-4
    cov = np.diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]) * 1e-9
    filt.restart(at(100.0), 7, cov)
    assert filt.version_id == 7 and not filt.x_[:6].any()
    np.testing.assert_array_equal(filt.P_[:6, :6], cov)
    # The rates kept their estimate (decayed with the warm-up over the 100 s).
    assert filt.x_[6] == pytest.approx(1e-4 * np.exp(-100.0 / 3600.0), rel=1e-9)
    assert not filt.P_[:6, 6:].any()
    filt.restart(at(200.0), 8, np.full((6, 6), np.nan))
    np.testing.assert_array_equal(np.diag(filt.P_)[:6], DriftModel().offset_std ** 2)


def test_the_state_survives_a_round_trip_through_json(three_plates):
    drift = DriftConfig(walk_std=2e-6, seed=5)
    checks = SyntheticChecks(three_plates, drift, np.random.default_rng(5))
    filt = DriftFilter(ALL, T0, covariance=VERSION_COV, version_id=3)
    for k in range(1, 5):
        filt.update_contacts(at(1800.0 * k), checks.check(1800.0 * k, np.zeros(6)))
    state, window = filt.state_dict(), filt.window_
    assert state["checks"] == len(window) == 4 and "window" not in state
    again = DriftFilter.from_state_dict(
        json.loads(json.dumps(state, allow_nan=False)), json.loads(json.dumps(window))
    )
    assert again.state_dict() == state and again.window_ == window
    check = checks.check(1800.0 * 5, np.zeros(6))
    a, b = filt.update_contacts(at(9000.0), check), again.update_contacts(at(9000.0), check)
    assert a == b and again.state_dict() == filt.state_dict() and again.window_ == filt.window_


def _checked(three_plates, *, seed: int, n: int) -> tuple[SyntheticChecks, DriftFilter]:
    """Return synthetic checks and a filter that has taken ``n`` of them, 30 min apart."""
    checks = SyntheticChecks(
        three_plates, DriftConfig(walk_std=2e-6, seed=seed), np.random.default_rng(seed)
    )
    filt = DriftFilter(ALL, T0, covariance=VERSION_COV, version_id=3)
    for k in range(1, n + 1):
        filt.update_contacts(at(1800.0 * k), checks.check(1800.0 * k, np.zeros(6)))
    return checks, filt


def test_a_state_loaded_without_its_window_predicts_but_does_not_learn(three_plates):
    checks, filt = _checked(three_plates, seed=7, n=3)
    seen = DriftFilter.from_state_dict(filt.state_dict())
    for a, b in zip(seen.predicted(at(9000.0)), filt.predicted(at(9000.0)), strict=True):
        np.testing.assert_array_equal(a, b)
    assert seen.state_dict() == filt.state_dict()  # its count of checks is kept
    with pytest.raises(InputError, match="loaded without its learning window"):
        seen.update_contacts(at(9000.0), checks.check(9000.0, np.zeros(6)))
    with pytest.raises(InputError, match="holds 3 checks, got 2"):
        DriftFilter.from_state_dict(filt.state_dict(), filt.window_[1:])


def test_each_check_joins_the_stored_window_once_and_the_state_stays_small(three_plates):
    """The terms a store keeps beside the states rebuild the window; a state is a few kB."""
    checks = SyntheticChecks(
        three_plates, DriftConfig(walk_std=2e-6, seed=8), np.random.default_rng(8)
    )
    filt = DriftFilter(ALL, T0, covariance=VERSION_COV, version_id=3)
    kept: list = []
    for k in range(1, 251):  # more than the window's 200 checks
        filt.update_contacts(at(1800.0 * k), checks.check(1800.0 * k, np.zeros(6)))
        kept.extend(filt.take_joined() or [])
        if k % 7 == 0:
            filt.advance(at(1800.0 * k + 60.0))  # a write without a check adds nothing
            assert filt.take_joined() is None
    assert filt.take_joined() is None  # taken
    window = filt.window_
    assert len(window) == DriftModel().window == filt.state_dict()["checks"]
    assert kept[-len(window) :] == window
    size = len(json.dumps(filt.state_dict()))
    assert size < 5_000, size  # format 1 held the window too: 50 kB and more


def test_a_state_of_format_1_loads_with_the_window_it_holds(three_plates):
    _, filt = _checked(three_plates, seed=9, n=3)
    old = {**filt.state_dict(), "format": 1, "window": filt.window_}
    del old["checks"]  # as format 1 wrote it
    again = DriftFilter.from_state_dict(old)
    assert again.window_ == filt.window_ and again.state_dict() == filt.state_dict()


def test_a_state_of_another_format_is_refused():
    state = DriftFilter(ALL, T0).state_dict()
    with pytest.raises(InputError, match=r"format 99 is not one of \(1, 2\)"):
        DriftFilter.from_state_dict({**state, "format": 99})
    del state["x"]
    with pytest.raises(InputError, match="incomplete or malformed"):
        DriftFilter.from_state_dict(state)


def test_bad_inputs_are_refused_with_their_name():
    with pytest.raises(InputError, match="identifiable must be 6 booleans"):
        DriftFilter(np.ones(5, dtype=bool), T0)
    with pytest.raises(InputError, match="aware UTC datetime"):
        DriftFilter(ALL, T0.replace(tzinfo=None))
    filt = DriftFilter(ALL, at(100.0))
    with pytest.raises(InputError, match="before the filter's state"):
        filt.predicted(at(50.0))
    m = Measurement(np.zeros(2), np.zeros((3, 6)), np.ones(2))
    with pytest.raises(InputError, match="residuals"):
        filt.update_contacts(at(200.0), m)
    with pytest.raises(InputError, match="variances positive"):
        filt.update_contacts(at(200.0), Measurement(np.zeros(1), np.zeros((1, 6)), np.zeros(1)))
    with pytest.raises(InputError, match="knock_level"):
        DriftModel(knock_level=1.5)
