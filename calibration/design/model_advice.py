"""What a setup tells about the arm's whole model, and what to add: advice for a model level.

For a level (``calibration.identify.levels``: offsets, lengths, geometric)
and a noise model, before any contact: the poses a calibration would choose
(:func:`calibration.design.design.select` with the level), the posterior
they predict (:mod:`calibration.identify.prediction`: the solve's own MAP
information, its identified rule, its TCP error over the working volume),
and from it, in words:

- per parameter class (joint offsets, link lengths, the base placement, each
  link's placement translations and tilts, the flange), which parameters the
  contacts identify and which the prior holds, at its stated std;
- the motions of the arm that the physics says plates cannot see, each
  judged on the posterior: the arm's scale (a uniform scaling about a point
  on the plates: only a known length fixes it) and the rigid motions of the
  base that keep every known plate in place (ARCHITECTURE.md, "Known facts
  about the problem");
- the predicted TCP error for 30, 60 and 120 chosen contacts (and random ones
  for comparison);
- changes to the setup, each evaluated the same way: a second plate tilted
  about another axis, a third plate, a known distance (a step gauge of
  150 mm known to 2 um), an off-axis probe, all of them together; with what
  each would identify and the TCP error it predicts.

A motion is seen when the contacts know it better than the prior, the rule
of the identified set (information from the contacts above the prior's):
its posterior std below ``1 / sqrt(2)`` of its prior std. Its coordinate is
the prior-weighted least-squares one (the direction of least prior norm that
moves the TCP as the motion does, over the working volume), so the splits no
contact can tell apart (a shift along a joint's axis kept in two placements)
do not count.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from calibration.design.design import ContactPoses, Design, candidate_pool, select
from calibration.errors import IKFailed, InputError, PoorObservability
from calibration.identify.kinematic import working_volume
from calibration.identify.levels import Level, Prior, level
from calibration.identify.noise import NoiseModel
from calibration.identify.prediction import (
    PosteriorPrediction,
    map_rows,
    posterior,
    tcp_jacobian,
)
from calibration.io.setup import CellSetup, KnownDistance, Plate, Probe
from calibration.models.geometry import in_plane_axes
from calibration.models.kinematics import tcp_positions

MODEL_COUNTS = (30, 60, 120)
ADVICE_CONTACTS = 60  # the breakdown and the suggestions are for this many chosen contacts
RANDOM_DRAWS = 10
# The noise of a calibrated cell: a UR arm's joint readings and a force-sensed
# probe, as standard deviations (the service's default noise model of a robot).
CELL_NOISE = NoiseModel(q_std=1.2e-5, p_std=5e-6)
SEEN_RATIO = 1.0 / np.sqrt(2.0)  # posterior / prior std below this: the contacts know it better
REPRESENTED = 1e-3  # relative residual below which the level can move the arm as a motion does
AXIS_WORDS_COS = np.cos(np.radians(10.0))  # a direction within 10 deg of a base axis is named by it
TILT_RAD = 0.5  # a suggested plate's tilt (29 deg, as the example cells')
GAUGE_LENGTH_M = 0.150
GAUGE_STD_M = 2e-6
GAUGE_SIZE_M = (0.10, 0.10)
_AXES = tuple(zip("xyz", np.eye(3), strict=True))
NOTE = (
    "identified: the contacts know a parameter better than its prior (a pivot above 1 of "
    "the noise- and prior-scaled regressor, the solve's own rule); among parameters that "
    "move the arm alike the factorisation names one, so the count is what the setup fixes. "
    "TCP errors are RMS over the working volume (300 configurations) from the full "
    "posterior, what the prior holds included"
)


@dataclass(frozen=True, kw_only=True)
class ParameterClass:
    """One class of a level's parameters: which the contacts identify, which the prior holds.

    ``identified`` and ``held_by_prior`` name the parameters within the class
    ("dx", "tilt a", "joint 3"); ``prior_std`` is each held one's prior std
    [rad or m], ``units`` its unit.
    """

    name: str
    identified: tuple[str, ...]
    held_by_prior: tuple[str, ...]
    prior_std: tuple[float, ...]
    units: tuple[str, ...]

    @property
    def size(self) -> int:
        """Return the number of parameters in the class."""
        return len(self.identified) + len(self.held_by_prior)


@dataclass(frozen=True, kw_only=True)
class Motion:
    """A motion of the arm that plates may not see, judged on the predicted posterior.

    ``std`` and ``prior_std`` are those of its coordinate, in ``unit``
    ("1": a relative scale, "m": a shift, "rad": a turn); ``tcp_m`` the RMS
    TCP displacement over the working volume of one posterior std of it [m].
    """

    name: str
    seen: bool
    std: float
    prior_std: float
    unit: str
    tcp_m: float


@dataclass(frozen=True, kw_only=True)
class LevelForecast:
    """The level's predicted posterior for one number of contacts.

    ``random_tcp_m`` is the mean over random probing poses, None when no
    draw fixed every estimated plate.
    """

    contacts: int
    identified: int
    chosen_tcp_m: float
    chosen_tcp_max_m: float
    random_tcp_m: float | None


@dataclass(frozen=True, kw_only=True)
class ModelSuggestion:
    """A change to the setup and what the level would get from it (``contacts`` chosen).

    ``identified`` and ``tcp_error_m`` are None when the changed cell is out
    of reach (``detail`` says why). ``gains`` says in words what it adds:
    the motions it would see, and the classes whose identified count rises.
    """

    change: str
    identified: int | None = None
    tcp_error_m: float | None = None
    gains: tuple[str, ...] = ()
    detail: str = ""


@dataclass(frozen=True, kw_only=True)
class ModelAdvice:
    """What a setup identifies of a level's parameters, what the prior holds, what would help."""

    level: str
    noise: NoiseModel
    contacts: int
    parameters: int
    identified: int
    tcp_error_m: float
    tcp_error_max_m: float
    classes: tuple[ParameterClass, ...]
    motions: tuple[Motion, ...]
    forecasts: tuple[LevelForecast, ...]
    suggestions: tuple[ModelSuggestion, ...]

    def to_json(self) -> dict[str, object]:
        """Return the ``model`` object of ``zerocal advise --json`` (SI units)."""
        return {
            "level": self.level,
            "noise": {"q_std_rad": self.noise.q_std, "p_std_m": self.noise.p_std},
            "contacts": self.contacts,
            "parameters": self.parameters,
            "identified": self.identified,
            "tcp_error_predicted_m": self.tcp_error_m,
            "tcp_error_predicted_max_m": self.tcp_error_max_m,
            "classes": [
                {
                    "class": c.name,
                    "identified": list(c.identified),
                    "held_by_prior": list(c.held_by_prior),
                    "prior_std": list(c.prior_std),
                    "units": list(c.units),
                }
                for c in self.classes
            ],
            "motions": [m.__dict__ for m in self.motions],
            "predicted": [f.__dict__ for f in self.forecasts],
            "suggestions": [{**s.__dict__, "gains": list(s.gains)} for s in self.suggestions],
            "note": NOTE,
        }


def model_advice(
    setup: CellSetup,
    candidates: ContactPoses,
    random_pool: ContactPoses,
    rng: np.random.Generator,
    *,
    level_name: str = "geometric",
    noise: NoiseModel = CELL_NOISE,
    prior: Prior | None = None,
    counts: tuple[int, ...] = MODEL_COUNTS,
    contacts: int = ADVICE_CONTACTS,
    pool_size: int = 2000,
    pools: Mapping[str, ContactPoses] | None = None,
) -> ModelAdvice:
    """Return the advice for level ``level_name`` of ``setup``'s model.

    Parameters
    ----------
    candidates : ContactPoses
        The design's pool of ``setup`` (:func:`calibration.design.design.candidate_pool`).
    random_pool : ContactPoses
        Random probing poses of ``setup`` the random forecasts draw from.
    noise : NoiseModel
        The contacts' noise (default :data:`CELL_NOISE`, a calibrated cell's).
    counts : tuple of int
        The numbers of chosen contacts to forecast.
    contacts : int
        The number of chosen contacts the breakdown and the suggestions are for.
    pool_size : int
        Candidates sampled for each changed setup.
    pools : mapping of str to ContactPoses, optional
        Candidate pools already sampled for changes, by their description
        (:func:`model_variants`' words): used instead of sampling again.

    Raises
    ------
    InputError
        An unknown level, or ``contacts`` more than the pool holds.
    """
    lv = level(setup.robot, level_name, prior or Prior.of_setup(setup))
    workspace = working_volume(setup.robot)
    workspace_jac = tcp_jacobian(setup, lv, workspace)
    motions = _motions(setup, lv, workspace)
    forecasts = []
    designs: dict[int, Design] = {}
    for n in sorted({*counts, contacts}):
        if n > len(candidates):
            continue
        designs[n] = _design(setup, candidates, n, lv, noise)
        if n in counts:
            forecasts.append(
                _forecast(setup, lv, designs[n], random_pool, noise, workspace_jac, rng)
            )
    if contacts not in designs:
        raise InputError(
            "count", f"{contacts} contacts asked for, but the pool holds {len(candidates)}"
        )
    base = _prediction(designs[contacts])
    suggestions = _model_suggestions(
        setup, lv, base, motions, contacts, noise, rng, pool_size, pools
    )
    return ModelAdvice(
        level=lv.name,
        noise=noise,
        contacts=contacts,
        parameters=lv.size,
        identified=base.n_identified,
        tcp_error_m=base.tcp_error_m,
        tcp_error_max_m=base.tcp_error_max_m,
        classes=parameter_classes(base),
        motions=tuple(_judged(m, base) for m in motions),
        forecasts=tuple(forecasts),
        suggestions=tuple(suggestions),
    )


def _model_suggestions(
    setup: CellSetup,
    lv: Level,
    base: PosteriorPrediction,
    motions: list[_MotionDirection],
    contacts: int,
    noise: NoiseModel,
    rng: np.random.Generator,
    pool_size: int,
    pools: Mapping[str, ContactPoses] | None,
) -> list[ModelSuggestion]:
    """Return what each change of :func:`model_variants` would identify, against ``base``."""
    suggestions = []
    for change, variant in model_variants(setup):
        try:
            pool = (pools or {}).get(change) or candidate_pool(variant, pool_size, rng)
            prediction = _prediction(_design(variant, pool, contacts, lv, noise))
        except (IKFailed, InputError, PoorObservability) as exc:
            suggestions.append(ModelSuggestion(change=change, detail=f"not reachable ({exc})"))
            continue
        suggestions.append(
            ModelSuggestion(
                change=change,
                identified=prediction.n_identified,
                tcp_error_m=prediction.tcp_error_m,
                gains=_gains(base, prediction, motions),
            )
        )
    return suggestions


def _design(
    setup: CellSetup, candidates: ContactPoses, n: int, lv: Level, noise: NoiseModel
) -> Design:
    return select(setup, candidates, n, level=lv, q_std=noise.q_std, p_std=noise.p_std)


def _prediction(design: Design) -> PosteriorPrediction:
    if design.prediction is None:  # select(..., level=...) always predicts
        raise ValueError("a level's design carries its prediction")
    return design.prediction


def _forecast(
    setup: CellSetup,
    lv: Level,
    design: Design,
    random_pool: ContactPoses,
    noise: NoiseModel,
    workspace_jac: np.ndarray,
    rng: np.random.Generator,
) -> LevelForecast:
    """Return the designed poses' prediction beside the mean of random draws of as many."""
    chosen = _prediction(design)
    n = chosen.n_contacts
    random = []
    for _ in range(RANDOM_DRAWS if n <= len(random_pool) else 0):
        idx = rng.choice(len(random_pool), n, replace=False)
        rows = map_rows(setup, lv, random_pool.plate_index[idx], random_pool.q[idx], noise)
        try:
            drawn = posterior(rows, setup, workspace_jac)
        except PoorObservability:  # an estimated plate the draw left free
            continue
        random.append(drawn.tcp_error_m)
    return LevelForecast(
        contacts=n,
        identified=chosen.n_identified,
        chosen_tcp_m=chosen.tcp_error_m,
        chosen_tcp_max_m=chosen.tcp_error_max_m,
        random_tcp_m=float(np.mean(random)) if random else None,
    )


# Parameter classes


def parameter_class(name: str) -> tuple[str, str]:
    """Return the class of a level's parameter ``name`` and its name within the class.

    ``"joint 3 offset"`` -> ``("joint offsets", "joint 3")``; ``"link 2 length"``
    -> ``("link lengths", "link 2")``; ``"base dx"`` -> ``("base placement",
    "dx")``; ``"link 2 tilt a"`` -> ``("link 2 tilts", "tilt a")``; ``"link 2
    dz"`` -> ``("link 2 translations", "dz")``; ``"flange rz"`` ->
    ``("flange placement", "rz")``.
    """
    if name.endswith(" offset"):
        return "joint offsets", name.removesuffix(" offset")
    if name.endswith(" length"):
        return "link lengths", name.removesuffix(" length")
    placement, _, component = name.rpartition(" ")
    if component in ("a", "b"):  # "tilt a", "tilt b"
        placement, _, tilt = placement.rpartition(" ")
        component = f"{tilt} {component}"
    if placement in ("base", "flange"):
        return f"{placement} placement", component
    kind = "tilts" if component.startswith("tilt") else "translations"
    return f"{placement} {kind}", component


def parameter_classes(prediction: PosteriorPrediction) -> tuple[ParameterClass, ...]:
    """Return the level's parameters by class, in the level's order, identified or held."""
    lv = prediction.level
    groups: dict[str, list[tuple[str, bool, float, str]]] = {}
    for name, seen, std, column in zip(
        lv.names, prediction.identified, lv.prior_std, lv.basis.T, strict=True
    ):
        cls, short = parameter_class(name)
        groups.setdefault(cls, []).append((short, bool(seen), float(std), _unit(column)))
    return tuple(
        ParameterClass(
            name=cls,
            identified=tuple(s for s, seen, _, _ in members if seen),
            held_by_prior=tuple(s for s, seen, _, _ in members if not seen),
            prior_std=tuple(std for _, seen, std, _ in members if not seen),
            units=tuple(unit for _, seen, _, unit in members if not seen),
        )
        for cls, members in groups.items()
    )


def _unit(column: np.ndarray) -> str:
    """Return the unit of a level's column of ``theta``: rad for offsets and turns, else m."""
    entry = int(np.flatnonzero(column)[0])
    if entry < 6:
        return "rad"
    return "m" if (entry - 6) % 6 < 3 else "rad"


# Motions that plates may not see


@dataclass(frozen=True, eq=False)
class _MotionDirection:
    name: str
    short: str  # the name without where it is about
    unit: str
    direction: np.ndarray  # (m,) the level's parameters per unit of the motion
    rms_m: float  # RMS TCP displacement over the working volume per unit [m]


def _motions(setup: CellSetup, lv: Level, workspace: np.ndarray) -> list[_MotionDirection]:
    """Return the scale and the base motions that keep the known plates, as the level makes them.

    A turn, or the scale, may come with any of the lost shifts (a turn about
    a vertical axis through the plate is one about the base's axis and a
    shift along the plate: both keep the plate in place); a motion the level
    cannot make even so (its parameters do not move the TCP that way over
    the working volume) is left out.
    """
    tcp = tcp_positions(setup.robot, workspace, setup.probe.tcp_in_flange)
    known = [p for p in setup.plates if not p.estimate]
    on = known or list(setup.plates)
    normals = np.array([p.normal for p in on])
    points = np.array([p.point + setup.probe.radius * p.normal for p in on])
    centre = points.mean(axis=0)
    heights = np.einsum("ij,ij->i", normals, points)
    correction, *_ = np.linalg.lstsq(normals, heights - normals @ centre, rcond=1e-6)
    point = centre + correction
    rank = np.linalg.matrix_rank(normals, tol=1e-6) if known else 0
    where = {
        0: "the plates' centre",
        1: "a point on the plate" + ("s" if len(known) > 1 else ""),
        2: "a point on the line where the plates meet",
        3: "the point where the plates meet",
    }[rank]
    base = [(name, unit, v + np.cross(w, tcp)) for name, unit, v, w in _base_motions(known)]
    shifts = [field for _, unit, field in base if unit == "m"]
    scale = f"the arm's scale (a uniform scaling about {where}, {_vector(point)} m)"
    fields = [(scale, "1", tcp - point), *base]
    jac = tcp_jacobian(setup, lv, workspace).reshape(-1, lv.size) * lv.prior_std
    out = []
    for name, unit, displacement in fields:
        target = displacement.ravel()
        companions = [f.ravel() for f in shifts] if unit != "m" else []
        stacked = np.column_stack([jac, *companions]) if companions else jac
        solution, *_ = np.linalg.lstsq(stacked, target, rcond=None)
        if np.linalg.norm(stacked @ solution - target) > REPRESENTED * np.linalg.norm(target):
            continue
        scaled = solution[: lv.size]
        made = (jac @ scaled).reshape(-1, 3)  # the motion as the level makes it
        out.append(
            _MotionDirection(
                name=name,
                short=name.split(" (a uniform")[0],
                unit=unit,
                direction=scaled * lv.prior_std,
                rms_m=float(np.sqrt(np.mean(np.sum(made**2, axis=1)))),
            )
        )
    return out


def _base_motions(known: list[Plate]) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """Return the rigid motions of the base that keep every known plate in place.

    Each as (name, unit, v, w): the twist about the base origin [m per unit,
    rad per unit] that moves a point x by ``v + w x x``.
    """
    zero = np.zeros(3)
    if not known:
        every = "(every plate is estimated)"
        return [
            *((f"a shift of the base along {a} {every}", "m", e, zero) for a, e in _AXES),
            *((f"a turn of the base about {a} {every}", "rad", zero, e) for a, e in _AXES),
        ]
    normals = np.array([p.normal for p in known])
    _, s, vt = np.linalg.svd(normals)
    rank = int(np.sum(s > 1e-6 * s[0]))
    if rank == 1:
        normal = known[0].normal
        u, v = in_plane_axes(normal[None])
        plate = "the plate" if len(known) == 1 else "the plates"
        whose = "the plate's" if len(known) == 1 else "the plates'"
        point = known[0].point
        return [
            (f"a shift of the base along {plate} ({_direction(u[0])})", "m", u[0], zero),
            (f"a shift of the base along {plate} ({_direction(v[0])})", "m", v[0], zero),
            (
                f"a turn of the base about {whose} normal ({_direction(normal)})",
                "rad",
                -np.cross(normal, point),
                normal,
            ),
        ]
    if rank == 2:
        line = vt[-1]
        words = f"a shift of the base along the line where the plates meet ({_direction(line)})"
        return [(words, "m", line, zero)]
    return []


def _judged(motion: _MotionDirection, prediction: PosteriorPrediction) -> Motion:
    """Return ``motion`` judged on ``prediction``'s posterior."""
    std, prior_std = _coordinate_std(motion, prediction)
    return Motion(
        name=motion.name,
        seen=bool(std < SEEN_RATIO * prior_std),
        std=std,
        prior_std=prior_std,
        unit=motion.unit,
        tcp_m=std * motion.rms_m,
    )


def _coordinate_std(
    motion: _MotionDirection, prediction: PosteriorPrediction
) -> tuple[float, float]:
    """Return the posterior and the prior std of the motion's coordinate.

    The coordinate of parameters ``phi`` along direction ``d`` in the prior's
    metric: ``u . phi`` with ``u = P^-1 d / (d^T P^-1 d)`` (``P`` the prior
    covariance), so that ``u . d = 1``.
    """
    precision = 1.0 / prediction.level.prior_std**2
    norm = float(motion.direction @ (precision * motion.direction))
    functional = precision * motion.direction / norm
    return float(np.sqrt(functional @ prediction.covariance @ functional)), float(
        np.sqrt(1.0 / norm)
    )


def _gains(
    base: PosteriorPrediction, changed: PosteriorPrediction, motions: list[_MotionDirection]
) -> tuple[str, ...]:
    """Return in words what ``changed`` identifies that ``base`` does not.

    The motions it would see, and more joint offsets; the other classes'
    counts move between parameters that act alike (the factorisation's
    choice), so only the total says what the change fixes.
    """
    gains = [
        f"would identify {motion.short}"
        for motion in motions
        if _judged(motion, changed).seen and not _judged(motion, base).seen
    ]
    for old, new in zip(parameter_classes(base), parameter_classes(changed), strict=True):
        if old.name == "joint offsets" and len(new.identified) > len(old.identified):
            joints = sorted(set(new.identified) - set(old.identified))
            gains.append(f"would identify the offset of {', '.join(joints)}")
    return tuple(gains)


def _direction(unit: np.ndarray) -> str:
    """Return a base-frame direction in words: its axis when within 10 deg of one."""
    unit = unit / np.linalg.norm(unit)
    axis = int(np.argmax(np.abs(unit)))
    if abs(unit[axis]) >= AXIS_WORDS_COS:
        return f"base {'xyz'[axis]}"
    return _vector(unit)


def _vector(vector: np.ndarray) -> str:
    """Return a vector in a base frame's words, two decimals: ``[0.45, 0.00, 0.10]``."""
    rounded = np.round(np.asarray(vector, float), 2) + 0.0  # + 0.0: no "-0.00"
    return "[" + ", ".join(f"{v:.2f}" for v in rounded) + "]"


# Changes to the setup


def model_variants(setup: CellSetup) -> list[tuple[str, CellSetup]]:
    """Return the changes worth trying for a model level, each as (description, new setup).

    A second plate (the first turned a quarter about the base's vertical
    axis, tilted about another axis), a third plate (flat, or tilted where a
    flat one exists), a known distance (a step gauge), an off-axis probe when
    the probe is on the flange axis, and all of these together.
    """
    variants: list[tuple[str, CellSetup]] = []
    tcp = setup.probe.tcp_in_flange
    probe = None
    if np.hypot(tcp[0], tcp[1]) < 0.02:
        probe = Probe(tcp_in_flange=tcp + np.array([0.03, 0.0, 0.0]), radius=setup.probe.radius)
        variants.append(
            (
                "mount the probe 30 mm off the flange axis (tcp x + 0.03 m)",
                replace(setup, probe=probe),
            )
        )
    first = setup.plates[0]
    added: list[Plate] = []
    if len(setup.plates) == 1:
        second = _turned(first, np.pi / 2, _unique(setup, "second"))
        added.append(second)
        variants.append(
            (
                f"a second plate {_tilt_words(second)}, at {_vector(second.point)} m",
                replace(setup, plates=(*setup.plates, second)),
            )
        )
    if len(setup.plates) <= 2:
        third = _third(first, [*setup.plates, *added], _unique(setup, "third"))
        added.append(third)
        where = f"{_tilt_words(third)}, at {_vector(third.point)} m"
        words = f"a third plate {where}"
        if len(setup.plates) == 1:
            words = f"a second and a third plate (the second as above, the third {where})"
        variants.append((words, replace(setup, plates=(*setup.plates, *added))))
    if not setup.distances:
        low, high = _gauge(setup, first)
        gauge = (
            f"a known distance (a step gauge of {GAUGE_LENGTH_M * 1e3:.0f} mm, std "
            f"{GAUGE_STD_M * 1e6:.0f} um: two flat faces, estimated, at "
            f"{_vector(low.point)} and {_vector(high.point)} m)"
        )
        variants.append((gauge, _with_gauge(setup, (*setup.plates, low, high))))
        if added or probe is not None:
            together = _with_gauge(setup, (*setup.plates, *added, low, high))
            if probe is not None:
                together = replace(together, probe=probe)
            variants.append(("all of these together", together))
    return variants


def _with_gauge(setup: CellSetup, plates: tuple[Plate, ...]) -> CellSetup:
    """Return ``setup`` with ``plates``, whose last two are a gauge's faces, and their distance."""
    n = len(plates)
    known = KnownDistance(first=n - 2, second=n - 1, distance=GAUGE_LENGTH_M, std=GAUGE_STD_M)
    return replace(setup, plates=plates, distances=(*setup.distances, known))


def _turned(plate: Plate, angle: float, name: str) -> Plate:
    """Return ``plate`` turned by ``angle`` about the base z axis, tilted ``TILT_RAD`` outward.

    A flat plate's copy is tilted away from the base (it would add no new
    normal otherwise).
    """
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    point = turn @ plate.point
    normal = turn @ plate.normal
    if np.hypot(normal[0], normal[1]) < 0.1:
        radial = np.array([point[0], point[1], 0.0])
        radial = radial / max(np.linalg.norm(radial), 1e-9)
        normal = np.cos(TILT_RAD) * np.array([0.0, 0.0, 1.0]) + np.sin(TILT_RAD) * radial
    return Plate(name=name, point=point, normal=normal / np.linalg.norm(normal), size=plate.size)


def _third(first: Plate, plates: list[Plate], name: str) -> Plate:
    """Return the third plate whose normal adds most to those of ``plates``.

    Candidates: a flat plate at the first's place turned 225 deg about the
    base z axis, 0.1 m lower (as the three-plate example's), and the first
    turned a quarter the other way.
    """
    c, s = np.cos(np.radians(225.0)), np.sin(np.radians(225.0))
    point = np.array(
        [
            c * first.point[0] - s * first.point[1],
            s * first.point[0] + c * first.point[1],
            max(first.point[2] - 0.1, 0.0),
        ]
    )
    flat = Plate(name=name, point=point, normal=np.array([0.0, 0.0, 1.0]), size=first.size)
    options = [flat, _turned(first, -np.pi / 2, name)]
    normals = np.array([p.normal for p in plates])

    def spread(option: Plate) -> float:
        return float(np.linalg.svd(np.vstack([normals, option.normal]), compute_uv=False)[-1])

    return max(options, key=spread)


def _gauge(setup: CellSetup, first: Plate) -> tuple[Plate, Plate]:
    """Return a step gauge's two faces: flat, estimated, ``GAUGE_LENGTH_M`` apart.

    Diagonally from the first plate (its direction from the base turned by
    135 deg), running radially with its low face nearer the base, as
    ``examples/cell_gauge.toml``'s: the arm reaches the low face without
    passing over the high one.
    """
    reach = max(float(np.hypot(first.point[0], first.point[1])), 0.3) / 0.45
    azimuth = np.arctan2(first.point[1], first.point[0]) + np.radians(135.0)
    radial = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    low = Plate(
        name=_unique(setup, "gauge_low"),
        point=0.40 * reach * radial + 0.05 * up,
        normal=up,
        size=GAUGE_SIZE_M,
        estimate=True,
    )
    high = Plate(
        name=_unique(setup, "gauge_high"),
        point=0.62 * reach * radial + (0.05 + GAUGE_LENGTH_M) * up,
        normal=up,
        size=GAUGE_SIZE_M,
        estimate=True,
    )
    return low, high


def _tilt_words(plate: Plate) -> str:
    """Return how ``plate`` is tilted from flat: "flat" or "tilted 29 deg about base x"."""
    angle = float(np.degrees(np.arccos(np.clip(plate.normal[2], -1.0, 1.0))))
    if angle < 1.0:
        return "flat"
    axis = np.cross([0.0, 0.0, 1.0], plate.normal)
    return f"tilted {angle:.0f} deg about {_direction(axis)}"


def _unique(setup: CellSetup, name: str) -> str:
    """Return ``name``, suffixed until no plate of ``setup`` has it."""
    taken = set(setup.plate_names)
    candidate, k = name, 1
    while candidate in taken:
        k += 1
        candidate = f"{name}_{k}"
    return candidate
