"""Properties of the solver (hypothesis): invariance to row and plate order, domain errors only.

Kept small (a few seconds in all): the cases share one set of contacts and
draw only permutations, priors and noise levels.
"""

from __future__ import annotations

import tomllib

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration.design.synthetic import synthesize
from calibration.errors import ZerocalError
from calibration.identify.noise import NoiseModel
from calibration.identify.solver import SolveOptions, solve
from calibration.io.samples import ContactSamples
from calibration.io.setup import parse_setup
from tests.support.cells import THREE_PLATES

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])
DOC = tomllib.loads(THREE_PLATES)
DOC["planes"][2]["estimate"] = True  # one plate's pose estimated: its parameters move too
SETUP = parse_setup(DOC, "<test>")
SAMPLES, _ = synthesize(
    SETUP, 60, TRUE, np.random.default_rng(11), q_noise=2e-4, p_noise=2e-4, noise="gauss"
)
NOISES = [None, NoiseModel(2e-4, 2e-4)]
FAST = settings(max_examples=12, deadline=None, derandomize=True)


def _same(a, b) -> None:
    np.testing.assert_allclose(a.offsets, b.offsets, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.std, b.std, rtol=1e-7)
    assert a.verdict == b.verdict


@FAST
@given(st.permutations(range(len(SAMPLES))), st.sampled_from(NOISES))
def test_the_row_order_changes_nothing(order, noise):
    order = np.array(order)
    a = solve(SETUP, SAMPLES, noise=noise)
    b = solve(SETUP, SAMPLES.subset(order), noise=noise)
    _same(a, b)
    assert sorted(order[b.outliers].tolist()) == a.outliers.tolist()


@FAST
@given(st.permutations(range(len(DOC["planes"]))), st.sampled_from(NOISES))
def test_the_plate_order_in_the_setup_changes_nothing(order, noise):
    doc = {**DOC, "planes": [DOC["planes"][k] for k in order]}
    permuted = parse_setup(doc, "<permuted>")
    new_index = np.argsort(order)  # old plate k is now at new_index[k]
    samples = ContactSamples(plate_index=new_index[SAMPLES.plate_index], q_read=SAMPLES.q_read)
    a = solve(SETUP, SAMPLES, noise=noise)
    b = solve(permuted, samples, noise=noise)
    _same(a, b)
    planes_a = {p.name: p for p in a.planes}
    for plane in b.planes:
        np.testing.assert_allclose(plane.normal, planes_a[plane.name].normal, atol=1e-9)


finite_prior = st.lists(
    st.floats(-2 * np.pi, 2 * np.pi, allow_nan=False), min_size=6, max_size=6
).map(np.array)
plausible = st.one_of(st.just(0.0), st.floats(1e-9, 0.1))


@settings(max_examples=25, deadline=None, derandomize=True)
@given(
    finite_prior,
    plausible,
    plausible,
    st.sampled_from(["cauchy", "huber", "linear"]),
    st.integers(12, 60),
)
def test_odd_but_valid_input_gives_a_result_or_a_domain_error(prior, q_std, p_std, loss, n):
    try:
        noise = NoiseModel(q_std, p_std)
    except ZerocalError:
        assert q_std == p_std == 0.0
        noise = None
    try:
        result = solve(
            SETUP,
            SAMPLES.subset(np.arange(n)),
            noise=noise,
            prior_offsets=prior,
            options=SolveOptions(loss=loss),
        )
    except ZerocalError:
        return
    assert np.all(np.isfinite(result.offsets))
    assert result.verdict.ok == (not result.verdict.reasons)
