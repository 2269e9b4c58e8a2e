"""The acceptance gates on real contacts of the MuJoCo emulator, and the held-out statistic.

The emulated cell is the example cell (UR5, one tilted plate, all six offsets
identifiable) with the hidden offsets of the issue (a few mrad) and the
default realism (encoder noise 1e-5 rad, 2^20 quantisation, stiff contact):
40 contacts probed once per module, every fifth held out (8), solved with the
noise model of the emulated cell. Each scenario is one seeded run.

The statistical checks use synthetic contacts with Gaussian noise on fixed
poses. With N trials, the mean of T (std 1) has a standard error of
1/sqrt(N) and the sample std of T a relative standard error of about
1/sqrt(2 N); the tolerances are 4 of those (a false failure about once in
16,000 runs).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from calibration.design.sampler import contacts_from_poses, sample_contact_poses
from calibration.design.synthetic import synthesize
from calibration.errors import InputError
from calibration.identify.noise import NoiseModel
from calibration.identify.problem import Planes
from calibration.identify.solver import solve
from calibration.io.samples import ContactSamples
from calibration.probing.procedure import probe_contacts
from service.commands.cell import EMULATED_NOISE
from service.runs.gates import (
    GATE_NAMES,
    Gate,
    GateConfig,
    GateReport,
    compare_predictions,
    evaluate_gates,
    fitted_planes,
    held_out_mask,
    solved_planes,
)
from sim.config import DEFAULT
from sim.emulator import Emulator
from tests.support.cells import OFFSETS, TILTED_OFF_AXIS, cell

ALL = np.ones(6, dtype=bool)
N_CONTACTS = 40
# The example plate, its guessed pose 1 mm too high (along z) and estimated.
PLATE_OFF_BY_A_MM = {"estimate": True, "point": [0.0, -0.45, 0.101]}


@pytest.fixture(scope="module")
def example():
    return cell(TILTED_OFF_AXIS)


@pytest.fixture(scope="module")
def contacts(example) -> ContactSamples:
    """40 contacts probed on the emulated example cell with the hidden OFFSETS."""
    emulator = Emulator(example, OFFSETS, np.random.default_rng(7), DEFAULT)
    plan = sample_contact_poses(example, N_CONTACTS, np.random.default_rng(3))
    probed = probe_contacts(emulator, example, plan)
    assert len(probed) == N_CONTACTS and not probed.failures
    return probed.to_samples()


def split(samples: ContactSamples, every: int = 5) -> tuple[ContactSamples, ContactSamples]:
    held = held_out_mask(len(samples), every)
    return samples.subset(~held), samples.subset(held)


def run_gates(setup, samples, active, *, noise=EMULATED_NOISE, expected=ALL, config=None):
    """Solve the fit contacts of ``samples`` and gate the candidate against ``active``."""
    fit, held = split(samples)
    result = solve(setup, fit, noise=noise, prior_offsets=np.asarray(active, float))
    report = evaluate_gates(
        setup, result, held, fit, active, expected, config or GateConfig(), noise
    )
    return report, result


def gate(report: GateReport, name: str) -> Gate:
    return report.gates[GATE_NAMES.index(name)]


def test_a_good_candidate_against_the_nominal_model_is_activated(example, contacts):
    report, _ = run_gates(example, contacts, np.zeros(6))
    assert report.outcome == "activate", report.summary()
    assert [g.name for g in report.gates] == list(GATE_NAMES)
    assert all(g.passed for g in report.gates)
    held = gate(report, "held_out").figures
    assert held["n_held_out"] == N_CONTACTS // 5
    # A few mrad of offsets put the nominal model millimetres off; the noise is microns.
    assert held["rms_active_m"] > 1e-4 > 1e-5 > held["rms_candidate_m"]
    assert held["t"] > GateConfig().held_out_margin
    assert held["active_within_noise"] is False
    assert report.summary().startswith("activate: all 4 gates passed")
    json.dumps(report.to_json())  # JSON-ready, as stored


def test_an_active_version_at_the_truth_leaves_nothing_to_gain(example, contacts):
    report, _ = run_gates(example, contacts, OFFSETS)
    held = gate(report, "held_out")
    assert report.outcome == "reject" and not held.passed
    assert held.figures["active_within_noise"] is True
    assert held.figures["t"] <= GateConfig().held_out_margin
    assert "nothing to gain" in held.reason and "within the noise" in held.reason
    # Every other gate was evaluated and passed: the held-out gate alone decided.
    assert [g.passed for g in report.gates] == [True, False, True, True]
    assert report.summary().startswith("reject: gate held_out failed: ")


def test_identical_predictions_fail_the_held_out_gate(example, contacts):
    fit, held = split(contacts)
    result = solve(example, fit, noise=EMULATED_NOISE)
    report = evaluate_gates(
        example, result, held, fit, result.offsets, ALL, GateConfig(), EMULATED_NOISE
    )
    held_out = gate(report, "held_out")
    assert not held_out.passed and held_out.figures["t"] is None
    assert "exactly as the active version does: nothing to gain" in held_out.reason
    assert gate(report, "jump").passed and report.outcome == "reject"


def test_a_noise_model_that_claims_too_little_noise_is_rejected_by_the_verdict(example, contacts):
    # The emulated contacts scatter by microns; this model claims a tenth of a micron.
    report, result = run_gates(example, contacts, np.zeros(6), noise=NoiseModel(1e-7, 1e-7))
    verdict = gate(report, "verdict")
    assert not result.verdict.ok and not verdict.passed
    assert report.outcome == "reject" and report.deciding is verdict
    assert verdict.figures["reasons"] == list(result.verdict.reasons)
    for reason in result.verdict.reasons:
        assert reason in verdict.reason
    assert "times the noise model" in verdict.reason
    assert report.summary().startswith("reject: gate verdict failed: the solve's verdict is not ok")
    assert all(g.reason for g in report.gates)  # every gate evaluated, every reason kept


def test_corrupted_contacts_are_rejected_by_the_verdict(example, contacts):
    # A third of the readings with joint 2 read 20 mrad off.
    q_read = contacts.q_read.copy()
    q_read[::3, 1] += 0.02
    corrupted = ContactSamples(plate_index=contacts.plate_index, q_read=q_read)
    report, result = run_gates(example, corrupted, np.zeros(6))
    assert not result.verdict.ok
    assert report.outcome == "reject" and report.deciding is gate(report, "verdict")
    assert "; ".join(result.verdict.reasons) in gate(report, "verdict").reason


def test_an_estimated_plate_that_hides_joint_1_fails_the_identified_gate(contacts):
    # An estimated plate absorbs a rotation of the cell about joint 1 (its gauge).
    setup = cell(TILTED_OFF_AXIS, plate0={"estimate": True})
    report, result = run_gates(setup, contacts, np.zeros(6))
    identified = gate(report, "identified")
    assert result.identifiable.tolist() == [False, *[True] * 5]
    assert not identified.passed and identified.figures["missing"] == ["q1"]
    assert identified.reason.startswith("q1 expected to be identified but not: q1: ")
    assert result.reasons[0] in identified.reason  # the solve's explanation travels along
    assert report.outcome == "reject" and report.deciding is identified
    # Held out against the nominal model with its own fitted plane, the candidate still wins.
    assert gate(report, "verdict").passed and gate(report, "held_out").passed
    # Expecting only what the setup can identify, the same candidate is activated.
    expected = np.array([False, *[True] * 5])
    assert run_gates(setup, contacts, np.zeros(6), expected=expected)[0].outcome == "activate"


def test_the_active_version_predicts_with_planes_fitted_for_its_offsets(contacts):
    """A plate guessed 1 mm off: the truth, given its own fitted plane, leaves nothing to gain.

    Control: with the guessed plane the truth misses the held-out contacts by
    about 0.9 mm, which the candidate (plane estimated by the solve) would beat.
    """
    setup = cell(TILTED_OFF_AXIS, plate0=PLATE_OFF_BY_A_MM)
    report, result = run_gates(setup, contacts, OFFSETS, expected=np.array([False, *[True] * 5]))
    held_out = gate(report, "held_out")
    assert not held_out.passed and "nothing to gain" in held_out.reason, held_out.reason
    assert held_out.figures["rms_active_m"] < 2e-5
    _, held = split(contacts)
    candidate = (setup, result.offsets, solved_planes(result))
    control = compare_predictions(
        held, candidate, (setup, OFFSETS, Planes.from_setup(setup)), EMULATED_NOISE
    )
    assert control.rms_active_m > 5e-4 and control.t > 100


def test_a_knock_beyond_the_bound_parks_the_candidate_naming_the_joint(example, contacts):
    """The truth is the active version with joint 3 knocked by 0.05 rad.

    The contacts carry the hidden OFFSETS; an active version 0.05 rad off
    them on joint 3 is that knock seen from the active version.
    """
    knock = np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
    report, result = run_gates(example, contacts, OFFSETS - knock)
    jump = gate(report, "jump")
    assert report.outcome == "park" and report.deciding is jump
    assert [g.passed for g in report.gates] == [True, True, True, False]
    assert jump.figures["largest_joint"] == "q3"
    assert abs(jump.figures["largest_jump_rad"] - 0.05) < 5 * result.std[2]
    assert "q3 by 50 mrad" in jump.reason and "the bound of 20 mrad" in jump.reason
    assert report.summary().startswith("park: gate jump failed: ")
    # Within a wider bound the same candidate is activated.
    wide = GateConfig(max_jump_rad=0.06)
    assert run_gates(example, contacts, OFFSETS - knock, config=wide)[0].outcome == "activate"


def test_without_held_out_contacts_the_held_out_gate_fails_saying_so(example, contacts):
    fit = contacts.subset(np.arange(8))
    none = contacts.subset(np.array([], dtype=int))
    result = solve(example, contacts, noise=EMULATED_NOISE)
    report = evaluate_gates(
        example, result, none, contacts, np.zeros(6), ALL, GateConfig(), EMULATED_NOISE
    )
    held_out = gate(report, "held_out")
    assert not held_out.passed and held_out.reason.startswith("no contact was held out")
    assert report.outcome == "reject"
    with pytest.raises(InputError, match="fit contacts"):
        evaluate_gates(example, result, none, fit, np.zeros(6), ALL, GateConfig(), EMULATED_NOISE)


# ---------------------------------------------------------------------------
# The held-out statistic (synthetic contacts, Gaussian noise, fixed poses).

Q_STD, P_STD = 2e-5, 1e-5
TRIALS = 400


def _trials(setup, candidate_offsets, active_offsets, n=30, seed=0):
    """Return T and its null std over TRIALS noise draws of n held-out contacts."""
    noise = NoiseModel(Q_STD, P_STD)
    poses = sample_contact_poses(setup, n, np.random.default_rng(seed))
    rng = np.random.default_rng(seed + 1)
    planes = Planes.from_setup(setup)
    t, null_std = [], []
    for _ in range(TRIALS):
        held = contacts_from_poses(
            setup, poses, OFFSETS, rng, q_noise=Q_STD, p_noise=P_STD, noise="gauss"
        )
        comparison = compare_predictions(
            held, (setup, candidate_offsets, planes), (setup, active_offsets, planes), noise
        )
        t.append(comparison.t)
        null_std.append(comparison.null_std)
    return np.array(t), np.array(null_std)


def test_t_is_standard_normal_when_both_versions_predict_equally_well(example):
    # Errors of +delta and -delta: equal expected chi-squares to first order.
    delta = np.array([1e-4, -1e-4, 1e-4, 1e-4, -1e-4, 1e-4])
    t, _ = _trials(example, OFFSETS + delta, OFFSETS - delta)
    assert abs(t.mean()) < 4 / math.sqrt(TRIALS), t.mean()
    assert abs(t.std(ddof=1) - 1.0) < 4 / math.sqrt(2 * TRIALS), t.std(ddof=1)


def test_t_grows_with_the_active_versions_error_as_derived(example):
    # A perfect candidate: E[T] = |mu_a / sigma| / 2 = null_std / 4, std 1.
    delta = np.array([3e-5, 0.0, -3e-5, 0.0, 3e-5, 0.0])
    t, null_std = _trials(example, OFFSETS, OFFSETS + delta)
    assert abs(t.mean() - null_std.mean() / 4) < 4 / math.sqrt(TRIALS), (t.mean(), null_std.mean())
    assert abs(t.std(ddof=1) - 1.0) < 4 / math.sqrt(2 * TRIALS)
    assert null_std.mean() / 4 > 2  # a gain of several sigma: the check has something to see


def test_the_comparison_does_not_depend_on_the_order_of_the_contacts(example):
    samples, _ = synthesize(example, 20, OFFSETS, np.random.default_rng(5), q_noise=1e-4)
    planes = Planes.from_setup(example)
    versions = ((example, OFFSETS, planes), (example, np.zeros(6), planes))
    order = np.random.default_rng(6).permutation(20)
    a = compare_predictions(samples, *versions, EMULATED_NOISE)
    b = compare_predictions(samples.subset(order), *versions, EMULATED_NOISE)
    for key, value in a.to_json().items():
        assert b.to_json()[key] == pytest.approx(value, rel=1e-12), key


def test_fitted_planes_recover_the_true_plane_from_exact_contacts():
    setup = cell(TILTED_OFF_AXIS, plate0=PLATE_OFF_BY_A_MM)
    truth = Planes.from_setup(cell(TILTED_OFF_AXIS))
    samples, _ = synthesize(cell(TILTED_OFF_AXIS), 12, OFFSETS, np.random.default_rng(9))
    planes = fitted_planes(setup, samples, OFFSETS, EMULATED_NOISE)
    np.testing.assert_allclose(planes.normals, truth.normals, atol=1e-9)
    np.testing.assert_allclose(planes.heights, truth.heights, atol=1e-9)
    # A plate the setup gives is not refitted, however far the contacts say it is.
    given = fitted_planes(
        cell(TILTED_OFF_AXIS, plate0={"point": [0, -0.45, 0.101]}), samples, OFFSETS, EMULATED_NOISE
    )
    assert given.heights[0] == pytest.approx(truth.heights[0] + 0.001 * truth.normals[0][2])


# ---------------------------------------------------------------------------
# Configuration, the held-out rows, the report.


def test_gate_config_defaults_and_round_trip():
    assert GateConfig.from_thresholds({}) == GateConfig()
    assert GateConfig().to_json() == {
        "held_out_every": 5,
        "held_out_margin": 3.0,
        "max_jump_rad": 0.02,
        "max_tcp_error_m": 5e-4,
    }
    given = {"held_out_every": 4, "held_out_margin": 2, "max_jump_rad": 0.01}
    config = GateConfig.from_thresholds({"gates": given, "filter": {"other": "keys"}})
    assert config == GateConfig(held_out_every=4, held_out_margin=2.0, max_jump_rad=0.01)
    assert isinstance(config.held_out_margin, float)
    assert GateConfig.from_thresholds({"gates": config.to_json()}) == config
    assert GateConfig.from_thresholds({"gates": {"max_jump_rad": 0.05}}).held_out_every == 5


@pytest.mark.parametrize(
    ("thresholds", "source", "words"),
    [
        ([], "thresholds", "must be an object"),
        ({"gates": [5]}, "gates", "must be an object"),
        ({"gates": {"held_out_evry": 5}}, "gates.held_out_evry", "not a gate setting"),
        ({"gates": {"held_out_every": 5.0}}, "gates.held_out_every", "integer"),
        ({"gates": {"held_out_every": True}}, "gates.held_out_every", "integer"),
        ({"gates": {"held_out_every": 1}}, "gates.held_out_every", "at least 2"),
        ({"gates": {"held_out_margin": "3"}}, "gates.held_out_margin", "number"),
        ({"gates": {"held_out_margin": -0.5}}, "gates.held_out_margin", ">= 0"),
        ({"gates": {"held_out_margin": math.nan}}, "gates.held_out_margin", "finite"),
        ({"gates": {"max_tcp_error_m": 0.5}}, "gates.max_tcp_error_m", "must be in (0, 0.1]"),
        ({"gates": {"max_tcp_error_m": 0}}, "gates.max_tcp_error_m", "must be in (0, 0.1]"),
        ({"gates": {"max_jump_rad": 0}}, "gates.max_jump_rad", "(0, pi]"),
        ({"gates": {"max_jump_rad": 4.0}}, "gates.max_jump_rad", "(0, pi]"),
        ({"gates": {"max_jump_rad": None}}, "gates.max_jump_rad", "number"),
    ],
)
def test_bad_gate_settings_are_refused_naming_the_key(thresholds, source, words):
    with pytest.raises(InputError) as caught:
        GateConfig.from_thresholds(thresholds)
    assert caught.value.source == source
    assert words in caught.value.problem


def test_a_gate_config_built_directly_is_checked_too():
    with pytest.raises(InputError, match=r"gates\.max_jump_rad"):
        GateConfig(max_jump_rad=-0.01)


@pytest.mark.parametrize(
    ("n", "every", "held"),
    [(10, 5, [4, 9]), (14, 5, [4, 9]), (4, 5, []), (0, 5, []), (7, 2, [1, 3, 5]), (5, 5, [4])],
)
def test_every_kth_contact_is_held_out(n, every, held):
    mask = held_out_mask(n, every)
    assert mask.dtype == bool and mask.shape == (n,)
    assert np.flatnonzero(mask).tolist() == held


@pytest.mark.parametrize(
    ("n", "every", "source"),
    [(10, 1, "gates.held_out_every"), (-1, 5, "contacts"), (3.0, 5, "contacts")],
)
def test_bad_held_out_arguments_are_refused(n, every, source):
    with pytest.raises(InputError) as caught:
        held_out_mask(n, every)
    assert caught.value.source == source


def _gates(*passed: bool) -> tuple[Gate, ...]:
    return tuple(
        Gate(name=name, passed=ok, reason=f"{name} reason", figures={})
        for name, ok in zip(GATE_NAMES, passed, strict=True)
    )


@pytest.mark.parametrize(
    ("passed", "outcome", "deciding"),
    [
        ((True, True, True, True), "activate", None),
        ((False, True, True, False), "reject", "verdict"),
        ((True, False, True, False), "reject", "held_out"),
        ((True, True, False, False), "reject", "identified"),
        ((True, True, True, False), "park", "jump"),
    ],
)
def test_the_first_failing_gate_decides(passed, outcome, deciding):
    report = GateReport.decide(_gates(*passed))
    assert report.outcome == outcome
    assert (report.deciding.name if report.deciding else None) == deciding
    assert report.to_json()["decided_by"] == deciding
    if deciding:
        assert report.summary() == f"{outcome}: gate {deciding} failed: {deciding} reason"


def test_a_report_needs_all_four_gates_in_order():
    gates = _gates(True, True, True, True)
    with pytest.raises(ValueError, match="gates must be"):
        GateReport.decide(gates[::-1])
    with pytest.raises(ValueError, match="gates must be"):
        GateReport.decide(gates[:3])


@pytest.mark.parametrize(
    ("active", "expected", "source"),
    [
        (np.zeros(5), ALL, "active offsets"),
        (np.full(6, np.nan), ALL, "active offsets"),
        (np.zeros(6), np.ones(6), "expected identifiable"),
        (np.zeros(6), ALL[:5], "expected identifiable"),
    ],
)
def test_malformed_inputs_are_refused_by_name(example, contacts, active, expected, source):
    fit, held = split(contacts)
    result = solve(example, fit, noise=EMULATED_NOISE)
    with pytest.raises(InputError) as caught:
        evaluate_gates(example, result, held, fit, active, expected, GateConfig(), EMULATED_NOISE)
    assert caught.value.source == source
