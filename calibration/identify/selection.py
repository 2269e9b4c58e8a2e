"""The model level chosen by the data: cross-validated prediction of contacts not seen.

A larger model always fits the contacts it was fitted to at least as well;
what it must do to be accepted is predict contacts it did not see. The
distinct poses are split into :data:`FOLDS` folds (every copy of a pose in
the same fold); each level is fitted without a fold and scored by the
noise-normalised squared residuals of that fold's contacts, summed over the
folds. A larger level is better by held-out contacts (:func:`held_out_better`)
only when its score is lower by at least :data:`MIN_IMPROVEMENT` and the
paired per-contact gain in the normalised residuals' size is more than
:data:`SIGNIFICANCE` standard errors. With 40 contacts the score alone moves by about 20 % from one
split of the noise to another, which without the paired test let a larger
model in on chance (seen on the ideal cell: lengths taken at 0.58 against
0.79, then 0.1 mm off in the workspace where the offsets alone were 0.006 mm).

Held-out contacts lie where the plates are, so they cannot see how a model
extrapolates to the rest of the workspace: a model that explains the
contacts with the wrong parameters (link lengths standing in for joint
compliance) predicts them well and the workspace badly.
``calibration.identify.kinematic.solve_model`` therefore also asks a larger
level for a lower predicted TCP error over the working volume.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.errors import ZerocalError
from calibration.identify.full_model import ModelFit, fit_level
from calibration.identify.levels import LEVELS, Level, Prior, level
from calibration.identify.noise import NoiseModel
from calibration.identify.repeats import find_repeats
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.kinematics import tcp_positions

FOLDS = 5
# A larger level must lower the held-out score by 10 %: below that the gain
# is within what the fold split alone moves the score (seen on the ideal
# cell, where no level beyond the offsets has anything to model).
MIN_IMPROVEMENT = 0.10
SIGNIFICANCE = 3.0  # standard errors (one-sided: 0.13 % of chance gains taken)
MIN_POSES_PER_FOLD = 2  # fewer distinct poses than FOLDS x this: no cross-validation


@dataclass(frozen=True, kw_only=True)
class LevelScore:
    """A level's cross-validated score: mean noise-normalised squared held-out residual."""

    level: str
    parameters: int
    score: float  # 1 when the level predicts unseen contacts to their noise
    held_out_rms_m: float
    folds: int
    error: str = ""  # why the level could not be scored ("" when it was)
    # The level's predicted TCP error over the working volume [m], when it was fitted.
    tcp_error_predicted_m: float = float("nan")
    terms: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)  # per row

    def to_json(self) -> dict[str, object]:
        """Return the score as a JSON-ready dict."""
        return {
            "level": self.level,
            "parameters": self.parameters,
            "score": None if not np.isfinite(self.score) else self.score,
            "held_out_rms_m": None if not np.isfinite(self.held_out_rms_m) else self.held_out_rms_m,
            "folds": self.folds,
            "error": self.error or None,
            "tcp_error_predicted_mm": (
                self.tcp_error_predicted_m * 1e3
                if np.isfinite(self.tcp_error_predicted_m)
                else None
            ),
        }


def fold_of_rows(plate_index: np.ndarray, q_read: np.ndarray, rng: np.random.Generator):
    """Return the fold (0..FOLDS-1) of each row: distinct poses dealt at random."""
    repeats = find_repeats(plate_index, q_read)
    pose_of_row = repeats.pose
    poses = rng.permutation(repeats.n_poses)
    fold_of_pose = np.empty(repeats.n_poses, dtype=int)
    fold_of_pose[poses] = np.arange(repeats.n_poses) % FOLDS
    return fold_of_pose[pose_of_row], repeats.n_poses


def held_out_residuals(
    setup: CellSetup,
    samples: ContactSamples,
    chosen: Level,
    *,
    noise: NoiseModel,
    start_offsets: np.ndarray,
    folds: np.ndarray,
) -> np.ndarray:
    """Return each row's residual [m] predicted by the level fitted without its fold."""
    predicted = np.full(len(samples), np.nan)
    for fold in range(FOLDS):
        out = folds == fold
        if not out.any():
            continue
        fit = fit_level(
            setup, samples.subset(~out), chosen, noise=noise, start_offsets=start_offsets
        )
        predicted[out] = predict_residuals(fit, setup, samples.subset(out))
    return predicted


def predict_residuals(fit: ModelFit, setup: CellSetup, samples: ContactSamples) -> np.ndarray:
    """Return the residuals [m] of ``samples`` under a fitted model and its planes."""
    model = fit.model(setup.robot)
    tcp = tcp_positions(model, samples.q_read + fit.offsets, setup.probe.tcp_in_flange)
    idx = samples.plate_index
    return np.einsum("ij,ij->i", fit.planes.normals[idx], tcp) - fit.planes.heights[idx]


def score_levels(
    setup: CellSetup,
    samples: ContactSamples,
    *,
    noise: NoiseModel,
    start_offsets: np.ndarray,
    prior: Prior,
    inliers: np.ndarray,
    variance: np.ndarray,
    seed: int = 0,
) -> tuple[LevelScore, ...]:
    """Return every level's cross-validated score, over the rows marked ``inliers``.

    ``inliers`` and ``variance`` come from a fit of all the contacts: an
    outlier is no test of a model, and every level is scored in the same unit.
    """
    folds, n_poses = fold_of_rows(samples.plate_index, samples.q_read, np.random.default_rng(seed))
    scores = []
    for name in LEVELS:
        chosen = level(setup.robot, name, prior)
        if n_poses < FOLDS * MIN_POSES_PER_FOLD:
            scores.append(_unscored(chosen, f"{n_poses} distinct poses: too few to cross-validate"))
            continue
        try:
            res = held_out_residuals(
                setup, samples, chosen, noise=noise, start_offsets=start_offsets, folds=folds
            )
        except ZerocalError as exc:
            scores.append(_unscored(chosen, str(exc)))
            continue
        terms = np.where(inliers, res**2 / variance, np.nan)
        used = np.isfinite(terms)
        scores.append(
            LevelScore(
                level=name,
                parameters=chosen.size,
                score=float(np.mean(terms[used])),
                held_out_rms_m=float(np.sqrt(np.mean(res[used] ** 2))),
                folds=FOLDS,
                terms=terms,
            )
        )
    return tuple(scores)


def _unscored(chosen: Level, why: str) -> LevelScore:
    return LevelScore(
        level=chosen.name,
        parameters=chosen.size,
        score=float("nan"),
        held_out_rms_m=float("nan"),
        folds=0,
        error=why,
    )


def held_out_better(candidate: LevelScore, best: LevelScore) -> bool:
    """Return True when ``candidate`` predicts held-out contacts better than ``best``, for sure.

    A level that could not be scored never is; one scored beats one that could not be.
    """
    if not np.isfinite(candidate.score):
        return False
    if not np.isfinite(best.score):
        return True
    both = np.isfinite(candidate.terms) & np.isfinite(best.terms)
    if np.count_nonzero(both) < 2:
        return False
    relative = float(np.mean(best.terms[both] - candidate.terms[both]))
    # The paired test on the normalised residuals' sizes |z|, not on z^2:
    # squares of a misfit are heavy-tailed (one contact at z^2 = 300 beside a
    # mean of 30), and their spread hid a gain of 30 to 0.3.
    gain = np.sqrt(best.terms[both]) - np.sqrt(candidate.terms[both])
    standard_error = float(np.std(gain, ddof=1)) / np.sqrt(len(gain))
    return (
        relative > MIN_IMPROVEMENT * best.score
        and float(np.mean(gain)) > SIGNIFICANCE * standard_error
    )
