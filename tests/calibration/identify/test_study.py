"""The paper's protocol: noise added as specified, runs recorded, Table 1 computed."""

from __future__ import annotations

import numpy as np

from calibration.design.synthetic import synthesize
from calibration.identify.study import Run, perturb, run_study, table1
from calibration.models.kinematics import tcp_positions
from tests.support.cells import TILTED_OFF_AXIS, cell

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
    assert all("distinct poses" in r.error for r in failed)
    ok = [r for r in runs if not r.error]
    assert all(r.identifiable == 6 and r.rms_error_rad > 0 for r in ok)
    assert all(r.predicted_rms_rad > 0 and r.min_singular_value > 0 for r in ok)


def _run(q_noise: float, size: int, error_rad: float, failed: bool = False) -> Run:
    return Run(
        q_noise=q_noise,
        p_noise=0.001,
        size=size,
        run=0,
        rms_error_rad=float("nan") if failed else error_rad,
        predicted_rms_rad=0.0,
        min_singular_value=0.0,
        identifiable=6,
        error="too few" if failed else "",
    )


def test_table1_averages_the_worst_run_of_each_size_from_70_to_130():
    runs = [
        _run(0.0005, 70, 0.002),
        _run(0.0005, 70, 0.004),  # the worst at 70
        _run(0.0005, 130, 0.006),  # the only one at 130
        _run(0.0005, 50, 0.100),  # below 70: not in the table
        _run(0.0005, 200, 0.100),  # above 130: not in the table
        _run(0.0005, 100, 0.0, failed=True),  # failed: not in the table
        _run(0.001, 100, 0.010),
    ]
    table = table1(runs, (0.0005, 0.001, 0.002), (0.001,))
    np.testing.assert_allclose(table[:2, 0], [0.005, 0.010])  # (0.004 + 0.006) / 2
    assert np.isnan(table[2, 0])  # no run at this noise
