"""The calibrated kinematic model: its checks, its JSON round trip, the robot model it gives."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.models.frames import with_frame_errors
from calibration.models.kinematic_model import N_PARAMETERS, KinematicModel
from calibration.models.kinematics import chain_state
from calibration.models.robots import dh_model


def _geometric(rng: np.random.Generator, level: str = "geometric") -> KinematicModel:
    covariance = np.diag(rng.uniform(1e-10, 1e-8, N_PARAMETERS))
    covariance[10, 10] = np.nan  # an unknown parameter
    return KinematicModel(
        level=level,  # type: ignore[arg-type]
        offsets=rng.normal(0, 1e-3, 6),
        frame_errors=np.hstack([rng.normal(0, 2e-4, (7, 3)), rng.normal(0, 4e-4, (7, 3))]),
        compliance=rng.uniform(1e-7, 1e-6, 6) if level == "elastic" else np.zeros(6),
        covariance=covariance,
        prior_std=np.full(N_PARAMETERS, 2.5e-4),
    )


def test_offsets_only_is_level_offsets_with_zero_frames_and_no_prior():
    model = KinematicModel.offsets_only([1e-3, 0, 0, 0, 0, -2e-3], np.eye(6) * 1e-8)
    assert model.level == "offsets"
    assert not np.any(model.frame_errors) and not np.any(model.compliance)
    assert model.prior_std is None
    np.testing.assert_array_equal(model.offsets_covariance, np.eye(6) * 1e-8)
    assert KinematicModel.offsets_only(np.zeros(6)).covariance is None


@pytest.mark.parametrize("level", ["geometric", "elastic"])
def test_json_round_trip_keeps_every_value_and_nan_as_null(level: str):
    model = _geometric(np.random.default_rng(3), level)
    doc = json.loads(json.dumps(model.to_json(), allow_nan=False))  # no NaN leaks into JSON
    assert doc["covariance"][10][10] is None
    back = KinematicModel.from_json(doc)
    assert back.level == level
    for name in ("offsets", "frame_errors", "compliance", "covariance", "prior_std"):
        np.testing.assert_array_equal(getattr(back, name), getattr(model, name))
    assert back.parameters.shape == (N_PARAMETERS,)
    np.testing.assert_array_equal(back.parameters[6:48], model.frame_errors.ravel())


def test_arrays_are_read_only_copies():
    offsets = np.zeros(6)
    model = KinematicModel.offsets_only(offsets)
    offsets[0] = 1.0
    assert model.offsets[0] == 0.0
    with pytest.raises(ValueError, match="read-only"):
        model.offsets[0] = 1.0


def test_robot_model_is_the_nominal_with_the_frame_errors():
    rng = np.random.default_rng(4)
    model = _geometric(rng)
    nominal = dh_model("ur5")
    q = rng.uniform(-3, 3, (20, 6))
    expected = chain_state(with_frame_errors(nominal, model.frame_errors), q).flange2base
    np.testing.assert_allclose(
        chain_state(model.robot_model(nominal), q).flange2base, expected, atol=1e-15
    )


def _fields(**change):
    fields = {
        "level": "geometric",
        "offsets": np.zeros(6),
        "frame_errors": np.zeros((7, 6)),
        "compliance": np.zeros(6),
        "covariance": None,
        "prior_std": np.ones(N_PARAMETERS),
    }
    fields.update(change)
    return fields


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"level": "full"}, "level must be one of offsets, lengths, geometric, elastic"),
        ({"offsets": np.zeros(5)}, r"offsets must be 6 finite numbers \[rad\], got shape \(5,\)"),
        ({"offsets": [0, 0, 0, 0, 0, np.nan]}, "offsets must be 6 finite numbers"),
        ({"frame_errors": np.zeros((6, 6))}, r"frame_errors must be 7 rows of 6 .* \(6, 6\)"),
        ({"compliance": np.ones(6)}, "compliance must be zero unless level 'elastic'"),
        (
            {"level": "elastic", "compliance": -np.ones(6)},
            "compliance must not be negative",
        ),
        (
            {"level": "offsets", "frame_errors": np.full((7, 6), 1e-4), "prior_std": None},
            "frame_errors must be zero at level 'offsets'",
        ),
        ({"covariance": np.eye(6)}, r"covariance at level 'geometric' must be 54x54.*\(6, 6\)"),
        (
            {"level": "offsets", "covariance": np.eye(54), "prior_std": None},
            "covariance at level 'offsets' must be 6x6",
        ),
        ({"covariance": np.full((54, 54), np.inf)}, "must be 54x54 .finite, NaN where unknown"),
        ({"prior_std": None}, "prior_std is needed at level 'geometric'"),
        ({"prior_std": np.ones(42)}, r"prior_std must be 54 finite non-negative numbers"),
        ({"prior_std": -np.ones(54)}, "prior_std must not be negative"),
        ({"level": "offsets"}, "prior_std must be None at level 'offsets'"),
    ],
)
def test_a_bad_field_is_refused_naming_it(change: dict, message: str):
    with pytest.raises(ValueError, match=message):
        KinematicModel(**_fields(**change))


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ([], "must be a JSON object, got list"),
        ({"level": "offsets"}, "missing offsets, frame_errors, compliance, covariance, prior_std"),
        (
            {**KinematicModel.offsets_only(np.zeros(6)).to_json(), "extra": 1},
            "unknown extra",
        ),
        (
            {**KinematicModel.offsets_only(np.zeros(6)).to_json(), "offsets": ["0"] * 6},
            "offsets must hold numbers, got '0'",
        ),
        (
            {**KinematicModel.offsets_only(np.zeros(6)).to_json(), "offsets": [None] * 6},
            "offsets must hold numbers, got None",
        ),
        (
            {
                **KinematicModel.offsets_only(np.zeros(6)).to_json(),
                "frame_errors": [[0.0] * 6, [0.0]],
            },
            "frame_errors: ",
        ),
    ],
)
def test_a_bad_document_is_refused_naming_what_is_wrong(doc, message: str):
    with pytest.raises(ValueError, match=message):
        KinematicModel.from_json(doc)
