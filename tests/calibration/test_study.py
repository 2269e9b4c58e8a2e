"""The paper's protocol: noise added as specified, runs recorded, Table 1 computed."""

from __future__ import annotations

import numpy as np
from cells import TILTED_OFF_AXIS, cell

from calibration.kinematics import tcp_positions
from calibration.sampler import synthesize
from calibration.study import perturb, run_study, table1

TRUE = np.array([0.004, -0.003, 0.005, -0.002, 0.003, -0.004])


def test_perturb_moves_contacts_along_the_normal_within_the_half_width():
    setup = cell(TILTED_OFF_AXIS)
    pool, _ = synthesize(setup, 200, TRUE, np.random.default_rng(1))
    noisy = perturb(setup, pool, np.random.default_rng(2), q_noise=0.0, p_noise=0.002)
    tcp = setup.probe.tcp_in_flange
    normal = setup.plates[0].normal
    shift = (
        tcp_positions(setup.robot, noisy.q_read, tcp) - tcp_positions(setup.robot, pool.q_read, tcp)
    ) @ normal
    assert np.max(np.abs(shift)) <= 0.002 * 1.001
    assert np.std(shift) > 0.002 / np.sqrt(3) * 0.8  # uniform, not a constant
    joints = perturb(setup, pool, np.random.default_rng(3), q_noise=0.001, p_noise=0.0)
    assert np.max(np.abs(joints.q_read - pool.q_read)) <= 0.001


def test_runs_and_table_follow_the_protocol():
    setup = cell(TILTED_OFF_AXIS)
    pool, _ = synthesize(setup, 120, TRUE, np.random.default_rng(4))
    calls = []
    runs = run_study(
        setup,
        pool,
        TRUE,
        np.random.default_rng(5),
        sizes=(6, 70, 100),
        q_noises=(0.0005,),
        p_noises=(0.001,),
        runs=3,
        progress=lambda done, total: calls.append((done, total)),
    )
    assert len(runs) == 9 and calls[-1] == (9, 9)
    failed = [r for r in runs if r.error]
    assert [r.size for r in failed] == [6, 6, 6]  # 6 contacts for 6 unknowns
    assert all(np.isnan(r.rms_error_rad) for r in failed)
    ok = [r for r in runs if not r.error]
    assert all(r.identifiable == 6 and r.rms_error_rad > 0 for r in ok)
    table = table1(runs, (0.0005,), (0.001,))
    worst = [max(r.rms_error_rad for r in ok if r.size == s) for s in (70, 100)]
    np.testing.assert_allclose(table[0, 0], np.mean(worst))
