"""The design's documented size bounds: refused at once, naming the option and the bound."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.design import MAX_CONTACTS, MAX_POOL, candidate_pool, check_counts, select
from calibration.design.sampler import sample_contact_poses
from calibration.errors import InputError
from tests.support.cells import TILTED_OFF_AXIS, cell


def test_a_huge_count_is_refused_before_any_work():
    setup = cell(TILTED_OFF_AXIS)
    pool = sample_contact_poses(setup, 20, np.random.default_rng(0))
    with pytest.raises(InputError, match=rf"^count: 10000000 contacts .* bound of {MAX_CONTACTS}"):
        select(setup, pool, 10_000_000)
    with pytest.raises(InputError, match="MAX_CONTACTS"):
        check_counts(n_contacts=MAX_CONTACTS + 1)


def test_a_huge_pool_is_refused_before_any_sampling():
    setup = cell(TILTED_OFF_AXIS)
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match=rf"^pool: a pool of 10000000 .* bound of {MAX_POOL}"):
        candidate_pool(setup, 10_000_000, rng)
    assert rng.integers(1 << 30) == np.random.default_rng(0).integers(1 << 30)  # nothing drawn


def test_counts_at_the_bounds_are_accepted():
    check_counts(n_contacts=MAX_CONTACTS, pool=MAX_POOL)
    check_counts()
