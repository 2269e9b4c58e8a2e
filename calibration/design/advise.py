"""Before anyone buys a plate: what a setup can identify, how well, and what would help.

Everything here is predicted from the linearised covariance of the
identification (the Cramer-Rao bound under the noise model), which the solver
attains (tests/calibration/identify/test_statistics.py); no contact is needed.
The offsets first (which the setup identifies, why not the others, the
predicted errors for 10 to 100 contacts, what would help), then, for a model
level beyond them (``model``: the whole geometric model by default), what the
setup identifies per parameter class, what the prior holds, and what to add
(:mod:`calibration.design.model_advice`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from calibration.design.design import candidate_pool, select
from calibration.design.model_advice import CELL_NOISE, ModelAdvice, model_advice
from calibration.design.sampler import ContactPoses, sample_contact_poses
from calibration.errors import IKFailed, InputError, PoorObservability
from calibration.identify.kinematic import workspace_configurations
from calibration.identify.levels import LEVELS, Prior
from calibration.identify.noise import NoiseModel
from calibration.identify.observability import explain, predicted_covariance
from calibration.identify.problem import estimated_plates
from calibration.io.setup import CellSetup, Plate, Probe
from calibration.models.kinematics import chain_state, tcp_position_jacobian
from calibration.models.robots import RobotModel

COUNTS = (10, 20, 30, 50, 100)
POOL = 2000
RANDOM_DRAWS = 10
TCP_NOTE = (
    "TCP errors are RMS over 500 random configurations and count the identifiable "
    "offsets only: an offset held at its prior adds its own (unknown) error"
)


def tcp_error_rms(
    robot: RobotModel, tcp_in_flange: np.ndarray, covariance: np.ndarray, q: np.ndarray
) -> float:
    """Return the RMS TCP position error [m] over configurations ``q`` (n, 6).

    ``covariance`` (6, 6) [rad^2] is the offset covariance; the error at one
    configuration is ``sqrt(trace(J C J^T))`` with J its position Jacobian.
    """
    _, jac = tcp_position_jacobian(robot, q, tcp_in_flange)
    per_config = np.einsum("nij,jk,nik->n", jac, covariance, jac)
    return float(np.sqrt(np.mean(per_config)))


@dataclass(frozen=True, kw_only=True)
class Prediction:
    """Predicted accuracy for one number of contacts [rad] and [m].

    The random figures are NaN (null in the JSON) when no random draw fixed
    every estimated plate.
    """

    contacts: int
    random_rms_rad: float
    chosen_rms_rad: float
    random_tcp_m: float
    chosen_tcp_m: float

    def to_json(self) -> dict[str, object]:
        """Return the prediction as the JSON has it: NaN as null."""
        return {k: None if v != v else v for k, v in self.__dict__.items()}


@dataclass(frozen=True, kw_only=True)
class Suggestion:
    """A change to the setup and what it would give with 30 chosen contacts."""

    change: str
    identifiable: tuple[bool, ...]
    chosen_rms_rad: float | None = None  # None when the changed cell is out of reach
    chosen_tcp_m: float | None = None


@dataclass(frozen=True, kw_only=True)
class Advice:
    """What a setup can identify, why not, how well, and what would help."""

    identifiable: tuple[bool, ...]
    reasons: tuple[str, ...]
    predictions: tuple[Prediction, ...]
    suggestions: tuple[Suggestion, ...]
    model: ModelAdvice | None = None

    def to_json(self) -> dict[str, object]:
        """Return the ``zerocal advise --json`` object (``model`` only with a level's advice)."""
        out: dict[str, object] = {
            "note": TCP_NOTE,
            "identifiable": list(self.identifiable),
            "reasons": list(self.reasons),
            "predicted": [p.to_json() for p in self.predictions],
            "suggestions": [
                {**s.__dict__, "identifiable": list(s.identifiable)} for s in self.suggestions
            ],
        }
        if self.model is not None:
            out["model"] = self.model.to_json()
        return out


def _predict(setup, pool, candidates, counts, noise: NoiseModel, workspace, rng):
    """Predict random poses drawn from ``pool`` and poses chosen from ``candidates``.

    A number of contacts fewer than the unknowns (offsets and estimated
    plates' poses) is left out; a random draw that leaves an estimated plate
    undetermined is not counted (NaN when no draw did).
    """
    tcp = setup.probe.tcp_in_flange
    out = []
    for n in counts:
        try:
            design = select(setup, candidates, n, q_std=noise.q_std, p_std=noise.p_std)
        except InputError:  # fewer contacts than unknowns
            continue
        covariances = []
        for idx in (rng.choice(len(pool), n, replace=False) for _ in range(RANDOM_DRAWS)):
            try:
                covariances.append(
                    predicted_covariance(setup, pool.q[idx], pool.plate_index[idx], noise)[0]
                )
            except PoorObservability:  # an estimated plate the draw left undetermined
                continue
        free = max(int(design.identifiable.sum()), 1)
        random_cov = np.mean(covariances, axis=0) if covariances else None
        out.append(
            Prediction(
                contacts=n,
                random_rms_rad=(
                    np.nan if random_cov is None else float(np.sqrt(np.trace(random_cov) / free))
                ),
                chosen_rms_rad=design.rms_error,
                random_tcp_m=(
                    np.nan
                    if random_cov is None
                    else tcp_error_rms(setup.robot, tcp, random_cov, workspace)
                ),
                chosen_tcp_m=tcp_error_rms(setup.robot, tcp, design.covariance, workspace),
            )
        )
    return tuple(out)


def _variants(setup: CellSetup) -> list[tuple[str, CellSetup]]:
    """Return changes worth trying on ``setup``, each as (description, new setup)."""
    variants = []
    tcp = setup.probe.tcp_in_flange
    if np.hypot(tcp[0], tcp[1]) < 0.02:
        moved = tcp + np.array([0.03, 0.0, 0.0])
        variants.append(
            (
                "mount the probe 30 mm off the flange axis (tcp x + 0.03 m)",
                replace(setup, probe=Probe(tcp_in_flange=moved, radius=setup.probe.radius)),
            )
        )
    first = setup.plates[0]
    u, _ = first.axes()
    tilt = np.radians(35.0)
    normal = np.cos(tilt) * first.normal + np.sin(tilt) * u
    second = Plate(
        name=f"{first.name}_tilted",
        point=first.point + 0.25 * u,
        normal=normal / np.linalg.norm(normal),
        size=first.size,
    )
    variants.append(
        (
            f"add a second plate beside {first.name}, tilted 35 deg towards its u axis",
            replace(setup, plates=(*setup.plates, second)),
        )
    )
    larger = tuple(replace(p, size=(1.5 * p.size[0], 1.5 * p.size[1])) for p in setup.plates)
    variants.append(("make every plate 1.5x larger", replace(setup, plates=larger)))
    return variants


def _unidentified_reasons(
    setup: CellSetup, pool: ContactPoses, free: np.ndarray
) -> tuple[str, ...]:
    """Return why each offset the poses of ``pool`` cannot identify is not identified, in words."""
    if free.all():
        return ()
    state = chain_state(setup.robot, pool.q)
    tcp = state.point(setup.probe.tcp_in_flange)
    estimated = estimated_plates(setup, pool.plate_index)
    return tuple(
        explain(int(j), setup, pool.plate_index, state.axes, state.origins, tcp, estimated)
        for j in np.flatnonzero(~free)
    )


def _suggestions(
    setup: CellSetup,
    rng: np.random.Generator,
    pool_size: int,
    q_std: float,
    p_std: float,
    workspace: np.ndarray,
    pools: dict[str, ContactPoses],
) -> list[Suggestion]:
    """Return what each change of :func:`_variants` would give with 30 chosen contacts.

    Each variant's candidate pool is kept in ``pools`` (by the change's
    words) for the model level's advice to reuse.
    """
    suggestions = []
    for change, variant in _variants(setup):
        try:
            variant_pool = pools[change] = candidate_pool(variant, pool_size, rng)
        except IKFailed as exc:
            suggestions.append(
                Suggestion(change=f"{change}: not reachable ({exc})", identifiable=(False,) * 6)
            )
            continue
        design = select(variant, variant_pool, 30, q_std=q_std, p_std=p_std)
        suggestions.append(
            Suggestion(
                change=change,
                identifiable=tuple(bool(v) for v in design.identifiable),
                chosen_rms_rad=design.rms_error,
                chosen_tcp_m=tcp_error_rms(
                    variant.robot, variant.probe.tcp_in_flange, design.covariance, workspace
                ),
            )
        )
    return suggestions


def advise(
    setup: CellSetup,
    rng: np.random.Generator,
    *,
    q_std: float = 0.0005 / np.sqrt(3),
    p_std: float = 0.001 / np.sqrt(3),
    counts: tuple[int, ...] = COUNTS,
    pool_size: int = POOL,
    model: str | None = "geometric",
    model_noise: NoiseModel = CELL_NOISE,
    prior: Prior | None = None,
) -> Advice:
    """Return what ``setup`` can identify and how well, and what would help.

    The default noise of the offsets' advice is the paper's realistic case
    (uniform +-0.0005 rad, +-0.001 m, given here as standard deviations).
    ``model`` names the level whose advice follows (one of
    :data:`calibration.identify.levels.LEVELS`; None for none), for contacts
    of ``model_noise`` (default a calibrated cell's: the paper's noise is
    larger than the errors a level beyond the offsets corrects) and the
    ``prior`` per parameter class (default :class:`Prior`).

    Raises
    ------
    InputError
        An unknown ``model``.
    """
    if model is not None and model not in LEVELS:
        raise InputError("--model", f"{model!r} is not one of {', '.join(LEVELS)}")
    noise = NoiseModel(q_std, p_std)
    pool = sample_contact_poses(setup, pool_size, rng)
    candidates = candidate_pool(setup, pool_size, rng)
    workspace = workspace_configurations(setup.robot, 500, rng)
    _, free = predicted_covariance(setup, pool.q, pool.plate_index, noise)
    reasons = _unidentified_reasons(setup, pool, free)
    predictions = _predict(setup, pool, candidates, counts, noise, workspace, rng)
    pools: dict[str, ContactPoses] = {}
    suggestions = _suggestions(setup, rng, pool_size, q_std, p_std, workspace, pools)
    level_advice = None
    if model is not None:
        level_advice = model_advice(
            setup,
            candidates,
            pool,
            rng,
            level_name=model,
            noise=model_noise,
            prior=prior,
            pool_size=pool_size,
            pools=pools,
        )
    return Advice(
        identifiable=tuple(bool(v) for v in free),
        reasons=reasons,
        predictions=predictions,
        suggestions=tuple(suggestions),
        model=level_advice,
    )
