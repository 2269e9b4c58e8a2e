"""The drift filter on real emulator contacts: a calibrated UR5e over an emulated shift.

The MuJoCo emulator (sim.emulator) hides offsets that warm up towards a
plateau, walk, and (in one test) get knocked; the filter sees only the
contacts of checks of five contacts at fixed poses, probed with
calibration.probing.procedure under the active version, which comes from a real
40-contact calibration on the same emulated cell. The truth, for the
assertions only: the TCP error ``sqrt(e^T M e)`` of the true offset error
``sim.drift.offsets_at - active`` with the filter's own metric M.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.sampler import sample_contact_poses
from calibration.identify.result import CalibrationResult
from calibration.identify.solver import solve
from calibration.probing.procedure import probe_contacts
from monitors.accuracy import current_error, tcp_error
from monitors.drift import DriftFilter
from monitors.measurement import check_measurement
from sim.drift import DriftConfig, Knock, offsets_at
from sim.emulator import Emulator
from tests.support.cells import OFFSETS
from tests.support.drift_synthetic import NOISE, at

THERMAL = (0.0, 4e-4, -3e-4, 2e-4, 0.0, 0.0)  # rad, about half a millimetre warm
WALK_STD = 2e-6  # rad/sqrt(s): 2.9 x the filter's default std, 8.6 x its intensity
CHECK_EVERY = 1200.0  # s


@pytest.fixture(scope="module")
def calibrated(three_plates) -> CalibrationResult:
    """The active version: 40 contacts on the emulated cell at its initial offsets."""
    emu = Emulator(three_plates, OFFSETS, np.random.default_rng(70))
    probed = probe_contacts(emu, three_plates, sample_contact_poses(three_plates, 40, _rng(71)))
    probed.raise_for_failure()
    result = solve(three_plates, probed.to_samples(), noise=NOISE)
    assert result.identifiable.all()
    return result


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


class _Shift:
    """An emulated arm drifting under ``drift``, checked at fixed poses under ``active``."""

    def __init__(self, setup, drift: DriftConfig, active: CalibrationResult, seed: int):
        self.setup, self.drift, self.active = setup, drift, active
        self.emu = Emulator(setup, drift, _rng(seed))
        # Two fixed sets of five poses, alternating: all six offsets seen every two checks.
        self.plans = [sample_contact_poses(setup, 5, _rng(seed + i)) for i in (1, 2)]
        self.filt = DriftFilter(
            active.identifiable, at(0.0), covariance=active.covariance, version_id=1
        )

    def check(self, k: int):
        """Run check ``k`` at ``k * CHECK_EVERY``; return (time [s], prior, update result)."""
        self.emu.advance(k * CHECK_EVERY - self.emu.time())
        probed = probe_contacts(
            self.emu, self.setup, self.plans[k % 2], offsets=self.active.offsets
        )
        probed.raise_for_failure()
        seconds = float(np.mean(probed.t))
        prior = self.filt.predicted(at(seconds))
        m = check_measurement(self.setup, probed.to_samples(), self.active.offsets, NOISE)
        return seconds, prior, self.filt.update_contacts(at(seconds), m)

    def truth(self, seconds: float, metric: np.ndarray) -> float:
        error = offsets_at(self.drift, seconds) - self.active.offsets
        return float(np.sqrt(error @ metric @ error))


def test_a_shift_keeps_the_truth_in_the_two_std_band(three_plates, metric, calibrated):
    """8 h, a check every 20 min: truth within 2 std >= 90 %, no false knock, walk learned."""
    drift = DriftConfig(initial=tuple(OFFSETS), thermal_plateau=THERMAL, walk_std=WALK_STD, seed=9)
    shift = _Shift(three_plates, drift, calibrated, seed=90)
    inside, nis = [], []
    for k in range(1, 25):
        seconds, (x, p), result = shift.check(k)
        truth = shift.truth(seconds, metric)
        for estimate in (tcp_error(x[:6], p[:6, :6], metric), current_error(shift.filt, metric)):
            inside.append(abs(truth - estimate.rms_m) <= 2 * estimate.std_m)
        nis.append(result.nis / result.dof)
        assert not result.knock_suspected, (k, result)
    assert np.mean(inside) >= 0.9, (np.mean(inside), inside)
    ratio = shift.filt.walk_intensity_ / WALK_STD**2
    assert 0.5 < ratio < 2.0, (shift.filt.walk_std_, WALK_STD, np.mean(nis))


def test_a_knock_is_flagged_at_the_first_check_after_it(three_plates, calibrated):
    """5 mrad on the elbow between the third and the fourth check."""
    knock = Knock(3 * CHECK_EVERY + 300.0, (0.0, 0.0, 0.005, 0.0, 0.0, 0.0))
    drift = DriftConfig(
        initial=tuple(OFFSETS), walk_std=WALK_STD, thermal_plateau=THERMAL, knocks=(knock,), seed=4
    )
    shift = _Shift(three_plates, drift, calibrated, seed=40)
    flagged = [shift.check(k)[2] for k in range(1, 6)]
    assert [r.knock_suspected for r in flagged] == [False, False, False, True, False]
    assert flagged[3].request == "calibration"
    mean, cov = shift.filt.offset_error()
    true_error = offsets_at(drift, 5 * CHECK_EVERY) - calibrated.offsets
    assert abs(mean[2] - true_error[2]) < 4 * np.sqrt(cov[2, 2]), (mean, true_error)
