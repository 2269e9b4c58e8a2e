"""Advice for a model level: per class, the motions plates cannot see, and what would help.

Pools are small (a few hundred candidates) to keep the runs short; the facts
checked are structural (what is lost, what a change adds), not the last
digit of a figure.
"""

from __future__ import annotations

import numpy as np
import pytest

from calibration.design.design import candidate_pool
from calibration.design.model_advice import (
    GAUGE_LENGTH_M,
    model_advice,
    model_variants,
    parameter_class,
)
from calibration.design.sampler import sample_contact_poses
from calibration.identify.levels import level
from calibration.io.setup import load_setup
from tests.support.cells import EXAMPLES, HORIZONTAL_AXIAL, TILTED_OFF_AXIS, setup_from_text

POOL = 500


def _advice(setup, level_name, seed=0):
    rng = np.random.default_rng(seed)
    candidates = candidate_pool(setup, POOL, rng)
    random_pool = sample_contact_poses(setup, POOL, rng)
    return model_advice(setup, candidates, random_pool, rng, level_name=level_name, pool_size=POOL)


def test_every_parameter_of_every_level_has_a_class():
    robot = setup_from_text(TILTED_OFF_AXIS).robot
    assert parameter_class("joint 3 offset") == ("joint offsets", "joint 3")
    assert parameter_class("link 2 length") == ("link lengths", "link 2")
    assert parameter_class("base tilt a") == ("base placement", "tilt a")
    assert parameter_class("link 4 dz") == ("link 4 translations", "dz")
    assert parameter_class("link 4 tilt b") == ("link 4 tilts", "tilt b")
    assert parameter_class("flange rz") == ("flange placement", "rz")
    classes = {parameter_class(n)[0] for n in level(robot, "geometric").names}
    assert classes == {
        "joint offsets",
        "base placement",
        "flange placement",
        *(f"link {k} {kind}" for k in range(1, 6) for kind in ("translations", "tilts")),
    }
    assert {parameter_class(n)[0] for n in level(robot, "lengths").names} == {
        "joint offsets",
        "link lengths",
    }


def test_the_changes_tried_on_one_plate_are_a_second_a_third_and_a_gauge():
    setup = setup_from_text(TILTED_OFF_AXIS)
    variants = dict(model_variants(setup))
    words = list(variants)
    assert words[0] == "a second plate tilted 29 deg about base y, at [0.45, 0.00, 0.10] m"
    assert words[1].startswith("a second and a third plate")
    assert words[2].startswith("a known distance (a step gauge of 150 mm, std 2 um")
    assert words[3] == "all of these together"
    gauge = variants[words[2]]
    (known,) = gauge.distances
    low, high = gauge.plates[known.first], gauge.plates[known.second]
    assert low.estimate and high.estimate and known.distance == GAUGE_LENGTH_M
    assert high.normal @ (high.point - low.point) == pytest.approx(GAUGE_LENGTH_M)
    assert len(variants["all of these together"].plates) == 5
    # The example cells are the three-plate layout this builds on.
    three = load_setup(EXAMPLES / "cell_three_plates.toml")
    assert [w.split(" (")[0] for w, _ in model_variants(three)] == ["a known distance"]
    assert model_variants(load_setup(EXAMPLES / "cell_gauge.toml")) == []


def test_three_known_plates_lose_only_the_scale_which_a_gauge_identifies():
    setup = load_setup(EXAMPLES / "cell_three_plates.toml")
    advice = _advice(setup, "geometric")
    assert (advice.parameters, advice.identified) == (42, 26)
    assert [f.contacts for f in advice.forecasts] == [30, 60, 120]
    (scale,) = advice.motions
    assert scale.name.startswith("the arm's scale (a uniform scaling about the point where")
    assert not scale.seen and scale.std == pytest.approx(scale.prior_std, rel=1e-3)
    (gauge,) = advice.suggestions
    assert gauge.identified == 27
    assert "would identify the arm's scale" in gauge.gains
    assert gauge.tcp_error_m is not None and gauge.tcp_error_m < advice.tcp_error_m / 2
    classes = {c.name: c for c in advice.classes}
    assert len(classes["joint offsets"].identified) == 6
    assert sum(len(c.identified) for c in advice.classes) == 26
    held = classes["flange placement"]
    assert held.size == 6 and len(held.prior_std) == len(held.held_by_prior)
    out = advice.to_json()
    assert out["identified"] == 26 and out["suggestions"][0]["identified"] == 27


def test_a_horizontal_plate_loses_the_base_turn_that_a_tilted_second_plate_finds():
    setup = setup_from_text(HORIZONTAL_AXIAL)
    advice = _advice(setup, "offsets")
    assert advice.identified == 4  # joints 1 and 6: the plate and the on-axis probe
    (turn,) = advice.motions  # the offsets make no shift and no scaling
    assert turn.name == "a turn of the base about the plate's normal (base z)"
    assert not turn.seen and turn.prior_std == pytest.approx(0.05)
    changes = {s.change.split(",")[0]: s for s in advice.suggestions}
    second = changes["a second plate tilted 29 deg about base x"]
    assert "would identify a turn of the base about the plate's normal (base z)" in second.gains
    assert "would identify the offset of joint 1" in second.gains
    probe = changes["mount the probe 30 mm off the flange axis (tcp x + 0.03 m)"]
    assert "would identify the offset of joint 6" in probe.gains
    together = changes["all of these together"]
    assert together.identified == 6
