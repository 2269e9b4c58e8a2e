"""The drift filter: a Kalman filter of a robot's offset error relative to its active version.

State ``x`` (12,): the offset error ``e = true offsets - active offsets`` [rad]
(6) and its rate ``r`` [rad/s] (6). The process model follows the emulator's
(and a real arm's) three drift sources (sim/drift.py, ARCHITECTURE.md "Known
facts about drift"):

- thermal warm-up towards a plateau, ``plateau (1 - exp(-t / tau))``: its rate
  obeys ``dr/dt = -r / tau`` exactly, so the rate is a first-order
  Gauss-Markov state with the thermal time constant ``tau`` (an hour for a UR
  arm's gearboxes). Its size is set by the rate prior (``rate_std``, plateau /
  tau with a 1 mrad plateau: 1 mm at 1 m) at start and at a power cycle, and
  decays with the warm-up; a power cycle (the arm cold again) restores it
  and widens the offsets by the plateau, the last warm-up going away by an
  unknown amount (:meth:`DriftFilter.event`); its own intensity ``rate_intensity`` is 0 by
  default, since a warm-up is a transient, not a stationary wander (a
  stationary one would claim a new warm-up every hour for ever);
- the slow random walk of the offsets, intensity ``q_e`` [rad^2/s] on ``e``
  (the emulator's ``walk_std^2``), learned per robot (monitors.noise_learning);
- knocks: not modelled as noise; a check whose normalised innovation squared
  fails the chi-square test at ``knock_level`` (99.9 %) is flagged, the
  offset covariance widened by ``knock_std^2`` and the check applied again.
  The test allows the walk to be ``walk_doubt^(1/sqrt(1+n))`` times the one
  learned from n checks, so a robot that drifts faster than the default is
  not taken for a knock while its walk is still being learned.

Irregular time steps: ``F`` and ``Q`` are the exact discretisation of the
continuous model over the elapsed time (closed form), so one 10 h step and
ten 1 h steps give the same covariance.

Measurements (:mod:`monitors.measurement`): a contact's residual under the
active version is ``-row . e + noise`` to first order. Offsets the setup
cannot identify have zero variance and no process noise: never moved,
reported as not monitored.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np
from filterpy.kalman import predict as kalman_predict
from filterpy.kalman import update as kalman_update
from scipy.stats import chi2

from calibration.errors import InputError
from calibration.identify.problem import N_OFFSETS
from monitors import noise_learning
from monitors.drift_model import DEFAULT_OFFSET_STD as DEFAULT_OFFSET_STD  # re-exported
from monitors.drift_model import DEFAULT_RATE_STD as DEFAULT_RATE_STD
from monitors.drift_model import DEFAULT_WALK_STD as DEFAULT_WALK_STD
from monitors.drift_model import EVENTS, SOURCE, DriftModel, UpdateResult
from monitors.drift_model import KNOCK_STD as KNOCK_STD
from monitors.drift_model import THERMAL_TIME_CONSTANT as THERMAL_TIME_CONSTANT
from monitors.measurement import Measurement, checked
from monitors.noise_learning import N_STATE, CheckTerms, transition


def _aware(t: datetime, what: str = "t") -> float:
    """Return ``t`` as POSIX seconds, refusing a naive datetime."""
    if not isinstance(t, datetime) or t.tzinfo is None or t.utcoffset() is None:
        raise InputError(SOURCE, f"{what} must be an aware UTC datetime, got {t!r}")
    return t.timestamp()


@dataclass
class _Learning:
    """The learned walk: ``scale`` times the default intensity, and its window of checks.

    ``window`` None: the filter was loaded without it (for predictions only,
    :meth:`DriftFilter.from_state_dict`); a check would have nothing to learn
    with. ``joined``: the checks added to the window since they were last
    taken (:meth:`DriftFilter.take_joined`), which the store keeps beside the
    state (the window itself is not in the state).
    """

    scale: float = 1.0
    window: list[CheckTerms] | None = field(default_factory=list)
    pending: CheckTerms | None = None  # a flagged check, kept until the next one says why
    joined: list[CheckTerms] = field(default_factory=list)
    checks: int = 0  # the window's length when it was not loaded

    def count(self) -> int:
        """Return how many checks the window holds (loaded or not)."""
        return self.checks if self.window is None else len(self.window)


class DriftFilter:
    """The drift filter of one robot (see the module docstring).

    Parameters
    ----------
    identifiable : ndarray, shape (6,), bool
        Offsets the robot's setup can identify: the monitored ones.
    t : datetime
        Time of the state (aware UTC), normally the active version's activation.
    model : DriftModel, optional
    version_id : int, optional
        The active version the error is relative to.
    covariance : ndarray, shape (6, 6), optional
        The active version's offset covariance [rad^2]; NaN or None on a
        monitored joint means ``model.offset_std``.

    Attributes
    ----------
    x_ : ndarray, shape (12,)
        Offset error [rad] then its rate [rad/s].
    P_ : ndarray, shape (12, 12)
    t_ : float
        POSIX time of the state [s].
    walk_intensity_ : float
        Learned random-walk intensity [rad^2/s].
    """

    def __init__(
        self,
        identifiable: np.ndarray,
        t: datetime,
        *,
        model: DriftModel | None = None,
        version_id: int | None = None,
        covariance: np.ndarray | None = None,
    ) -> None:
        mask = np.asarray(identifiable)
        if mask.shape != (N_OFFSETS,) or mask.dtype != bool:
            raise InputError(SOURCE, f"identifiable must be 6 booleans, got {mask!r}")
        self.monitored = mask.copy()
        self.model = model or DriftModel()
        self.t_ = _aware(t)
        self.version_id = version_id
        self._learning = _Learning()
        self.x_ = np.zeros(N_STATE)
        self.P_ = np.zeros((N_STATE, N_STATE))
        rates = np.flatnonzero(self.monitored) + N_OFFSETS
        self.P_[rates, rates] = self.model.rate_std**2
        self._set_offsets(covariance)

    # -- what the state says ----------------------------------------------
    @property
    def walk_intensity_(self) -> float:
        """The learned random-walk intensity [rad^2/s] (``walk_std^2`` before learning)."""
        return self._learning.scale * self.model.walk_std**2

    @property
    def time(self) -> datetime:
        """The time of the state (aware UTC)."""
        return datetime.fromtimestamp(self.t_, UTC)

    @property
    def walk_std_(self) -> float:
        """The learned random-walk intensity as a std [rad/sqrt(s)]."""
        return math.sqrt(self.walk_intensity_)

    def predicted(self, t: datetime) -> tuple[np.ndarray, np.ndarray]:
        """Return the state mean (12,) and covariance (12, 12) at ``t`` (no update)."""
        return self._predicted(self._at(t))[:2]

    def advance(self, t: datetime) -> None:
        """Propagate the state to ``t`` without a measurement (refuses a time before it)."""
        self._advance(self._at(t))

    def offset_error(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the current offset error mean (6,) [rad] and covariance (6, 6) [rad^2]."""
        return self.x_[:N_OFFSETS].copy(), self.P_[:N_OFFSETS, :N_OFFSETS].copy()

    # -- what changes it ----------------------------------------------------
    def restart(self, t: datetime, version_id: int | None, covariance: np.ndarray | None) -> None:
        """Start again from a newly activated version: error 0 with its covariance.

        The rates keep their estimate and variance (the arm is as warm as it
        was); their correlation with the old error is dropped.
        """
        self._advance(self._at(t))
        self.version_id = version_id
        self.x_[:N_OFFSETS] = 0.0
        self.P_[:N_OFFSETS, :] = 0.0
        self.P_[:, :N_OFFSETS] = 0.0
        self._set_offsets(covariance)

    def update_contacts(self, t: datetime, measurement: Measurement) -> UpdateResult:
        """Return the outcome of a check's (or a calibration's) contacts at ``t``.

        All contacts form one update. Their normalised innovation squared is
        tested against chi-square(m) at ``model.knock_level``; a failed test
        flags a knock, widens the offsets by ``model.knock_std`` and applies
        the contacts again, and requests a calibration. An accepted check joins
        the window the walk is learned from (a flagged one only when the next
        is flagged too). Calibration contacts, under the version that was
        active while they were made, go through here as well; the new
        version's activation is then :meth:`restart`.
        """
        y, rows, var = checked(measurement)
        at = self._at(t)
        if self.model.learn and self._learning.window is None:
            raise InputError(
                SOURCE,
                "this filter was loaded without its learning window (for predictions only): "
                "load it with the window to update it",
            )
        x, p, walk_share = self._predicted(at)
        h = np.zeros((len(y), N_STATE))
        h[:, :N_OFFSETS] = -rows * self.monitored  # y = -row . e (+ the unmonitored, unknown)
        r = np.diag(var)
        innovation = y - h @ x
        s = h @ p @ h.T + r
        walk = h @ walk_share @ h.T
        # The knock test allows for the walk being larger than learned so far.
        plausible = s + (self._walk_doubt() - 1.0) * self._learning.scale * walk
        nis = float(innovation @ np.linalg.solve(plausible, innovation))
        limit = float(chi2.ppf(self.model.knock_level, len(y)))
        knock = nis > limit
        if self.model.learn:
            terms = noise_learning.check_terms(
                rest=s - self._learning.scale * walk, walk=walk, innovation=innovation
            )
            self._learn(terms, knock)
        if knock:
            p = p + self._widening()
        self.x_, self.P_ = kalman_update(x, p, y, r, h)
        self.P_ = 0.5 * (self.P_ + self.P_.T)
        self.t_ = at
        return UpdateResult(
            kind="contacts",
            nis=nis,
            dof=len(y),
            limit=limit,
            knock_suspected=bool(knock),
            request="calibration" if knock else None,
        )

    def event(self, t: datetime, kind: str) -> UpdateResult:
        """Return the request an event of the cell controller makes, widening where it must.

        ``kind``: ``collision`` or ``joint_replaced`` (the offsets may have
        jumped: widened by ``model.knock_std``, a calibration is requested),
        ``protective_stop`` (a check), ``power_cycle`` (a check; the arm cools,
        so the warm-up rate's prior variance is restored, and the offsets are
        widened by the warm-up's plateau, ``rate_std x rate_time_constant`` a
        joint: the part of the error the last warm-up put there goes with the
        heat, by an amount the filter does not know. Without it the first
        check after a warm calibration and a night read the cool-down as a
        knock, 39 times in 40: tests/service/test_autonomy_bench.py).
        """
        if kind not in EVENTS:
            raise InputError(SOURCE, f"unknown event {kind!r}; expected one of {sorted(EVENTS)}")
        self._advance(self._at(t))
        if EVENTS[kind] == "calibration":
            self.P_ = self.P_ + self._widening()
        if kind == "power_cycle":
            offsets = np.flatnonzero(self.monitored)
            plateau = self.model.rate_std * self.model.rate_time_constant
            self.P_[offsets, offsets] += plateau**2
            rates = offsets + N_OFFSETS
            self.P_[rates, rates] = np.maximum(self.P_[rates, rates], self.model.rate_std**2)
        return UpdateResult(kind=kind, request=EVENTS[kind])

    def observe(
        self, t: datetime, value: float, gradient: np.ndarray, predicted: float, variance: float
    ) -> UpdateResult:
        """Return the outcome of a scalar observation ``value ~ predicted + gradient . de``.

        The generic linearised measurement behind the cell controller's
        observed TCP error (:func:`monitors.accuracy.observe_position_error`).
        A failed chi-square(1) test at ``model.knock_level`` widens the
        offsets and requests a calibration, as a knock.
        """
        at = self._at(t)
        x, p, _ = self._predicted(at)
        h = np.zeros((1, N_STATE))
        h[0, :N_OFFSETS] = np.asarray(gradient, dtype=float) * self.monitored
        s = float((h @ p @ h.T)[0, 0]) + variance
        nis = (value - predicted) ** 2 / s
        limit = float(chi2.ppf(self.model.knock_level, 1))
        knock = nis > limit
        if knock:
            p = p + self._widening()
        z = np.array([value - predicted + float((h @ x)[0])])
        self.x_, self.P_ = kalman_update(x, p, z, np.array([[variance]]), h)
        self.P_ = 0.5 * (self.P_ + self.P_.T)
        self.t_ = at
        return UpdateResult(
            kind="observation",
            nis=float(nis),
            dof=1,
            limit=limit,
            knock_suspected=bool(knock),
            request="calibration" if knock else None,
        )

    # -- persistence ----------------------------------------------------------
    def state_dict(self) -> dict[str, object]:
        """Return the filter as a JSON-ready dict (``format`` checked on load), without its window.

        The learning window (up to ``model.window`` checks, most of the
        filter's size) is not in it: ``checks`` says how many it holds, and
        the store keeps each check's terms once, beside the estimate of the
        update that added it (:meth:`take_joined`).
        """
        return {
            "format": FORMAT,
            "t": self.t_,
            "version_id": self.version_id,
            "monitored": self.monitored.tolist(),
            "x": self.x_.tolist(),
            "P": self.P_.tolist(),
            "model": {k: getattr(self.model, k) for k in _MODEL_KEYS},
            "walk_scale": self._learning.scale,
            "checks": self._learning.count(),
            "pending": None if self._learning.pending is None else self._learning.pending.to_json(),
        }

    @property
    def window_(self) -> list[list[list[float]]]:
        """The learning window's checks, oldest first, as JSON (:meth:`CheckTerms.to_json`)."""
        if self._learning.window is None:
            raise InputError(SOURCE, "this filter was loaded without its learning window")
        return [terms.to_json() for terms in self._learning.window]

    def take_joined(self) -> list[list[list[float]]] | None:
        """Return the checks added to the window since the last take, as JSON (None: none).

        Whoever stores :meth:`state_dict` stores these beside it, once
        (the store's ``walk_terms``); the next take starts empty.
        """
        joined, self._learning.joined = self._learning.joined, []
        return [terms.to_json() for terms in joined] or None

    @classmethod
    def from_state_dict(
        cls, state: dict[str, object], window: Sequence[object] | None = None
    ) -> DriftFilter:
        """Return the filter :meth:`state_dict` saved; refuses another format.

        ``window``: the learning window's checks, oldest first (JSON, as
        :attr:`window_`), exactly the state's ``checks`` of them; without it
        the filter is for predictions only (:meth:`update_contacts` refuses).
        A state of format 1 holds its window itself.
        """
        return _from_state(cls, state, window)

    @staticmethod
    def window_size(state: dict[str, object]) -> int:
        """Return how many checks the learning window of ``state`` holds (0 when it is inside)."""
        if isinstance(state, dict) and state.get("format") == FORMAT:
            checks = state.get("checks")
            if isinstance(checks, int) and not isinstance(checks, bool) and checks >= 0:
                return checks
            raise InputError(SOURCE, f"filter state has checks {checks!r}, not a count")
        return 0

    # -- inside -------------------------------------------------------------
    def _at(self, t: datetime) -> float:
        """Return ``t`` in POSIX seconds, refusing a time before the state's."""
        at = _aware(t)
        if at < self.t_:
            raise InputError(SOURCE, f"time {t.isoformat()} is before the filter's state")
        return at

    def _predicted(self, at: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return mean, covariance and the walk's per-unit-scale share of Q at POSIX ``at``."""
        dt = at - self.t_
        m = self.model
        f, q, walk = transition(
            dt, m.rate_time_constant, m.rate_intensity, self.walk_intensity_, self.monitored
        )
        x, p = kalman_predict(self.x_, self.P_, f, q)
        return x, 0.5 * (p + p.T), walk * self.model.walk_std**2

    def _advance(self, at: float) -> None:
        """Move the state to POSIX time ``at`` without a measurement."""
        self.x_, self.P_, _ = self._predicted(at)
        self.t_ = at

    def _walk_doubt(self) -> float:
        """Return the factor the walk may still exceed its learned intensity by.

        ``walk_doubt`` (10) before any check, its ``1 / sqrt(1 + n)`` power after
        n checks in the window (3.2 after 3, 1.4 after a day of 48): the
        spread of an intensity learned from n checks shrinks as ``1 / sqrt(n)``.
        """
        n = len(self._learning.window or ()) if self.model.learn else 0
        return float(self.model.walk_doubt ** (1.0 / math.sqrt(1.0 + n)))

    def _widening(self) -> np.ndarray:
        """Return the covariance a knock adds: ``knock_std^2`` on each monitored offset."""
        add = np.zeros((N_STATE, N_STATE))
        idx = np.flatnonzero(self.monitored)
        add[idx, idx] = self.model.knock_std**2
        return add

    def _set_offsets(self, covariance: np.ndarray | None) -> None:
        """Set the monitored offsets' covariance from a version's (NaN -> the prior)."""
        idx = np.flatnonzero(self.monitored)
        prior = np.eye(N_OFFSETS) * self.model.offset_std**2
        if covariance is not None:
            cov = np.asarray(covariance, dtype=float)
            if cov.shape != (N_OFFSETS, N_OFFSETS):
                raise InputError(SOURCE, f"covariance must be (6, 6), got {cov.shape}")
            if np.all(np.isfinite(cov[np.ix_(idx, idx)])):
                prior = cov
        self.P_[np.ix_(idx, idx)] = prior[np.ix_(idx, idx)]

    def _learn(self, terms: CheckTerms, knock: bool) -> None:
        """Add a check's terms to the window and learn the walk again.

        A flagged check is held back: a knock is not walk. When the next check
        is flagged too, the walk is faster than learned (a knock's widening
        would have made the next check consistent), and both join the window.
        """
        learning = self._learning
        if knock and learning.pending is None:
            self._learning = _Learning(learning.scale, learning.window, terms, learning.joined)
            return
        new = [terms] if learning.pending is None or not knock else [learning.pending, terms]
        assert learning.window is not None  # update_contacts refuses a filter without it
        window = [*learning.window, *new][-self.model.window :]
        scale = learning.scale
        if len(window) >= self.model.learn_after:
            scale = noise_learning.learned_scale(window, learning.scale)
        self._learning = _Learning(scale, window, joined=[*learning.joined, *new])


# 2: the learning window is kept beside the states (each check once), not in each;
# 1: every state held its whole window (about 50 kB of JSON once full). Both load.
FORMAT = 2
READABLE = (1, 2)
_MODEL_KEYS = tuple(DriftModel.__dataclass_fields__)


def _from_state(
    cls: type[DriftFilter], state: dict[str, object], window: Sequence[object] | None
) -> DriftFilter:
    """Return the filter of a :meth:`DriftFilter.state_dict` (format 2, or 1 with its window)."""
    if not isinstance(state, dict) or state.get("format") not in READABLE:
        found = state.get("format") if isinstance(state, dict) else state
        raise InputError(SOURCE, f"filter state format {found!r} is not one of {READABLE}")
    try:
        model = DriftModel(**state["model"])  # type: ignore[arg-type]
        t = float(state["t"])  # type: ignore[arg-type]
        filt = cls.__new__(cls)
        filt.monitored = np.asarray(state["monitored"], dtype=bool)
        filt.model = model
        filt.t_ = t
        filt.version_id = state["version_id"]  # type: ignore[assignment]
        filt.x_ = np.asarray(state["x"], dtype=float)
        filt.P_ = np.asarray(state["P"], dtype=float)
        pending = None if state["pending"] is None else CheckTerms.from_json(state["pending"])  # type: ignore[arg-type]
        filt._learning = _Learning(
            float(state["walk_scale"]),  # type: ignore[arg-type]
            _window(state, window),
            pending,
            checks=DriftFilter.window_size(state),
        )
    except (KeyError, TypeError, ValueError) as error:
        raise InputError(SOURCE, f"filter state is incomplete or malformed: {error}") from error
    if filt.x_.shape != (N_STATE,) or filt.P_.shape != (N_STATE, N_STATE):
        raise InputError(SOURCE, f"filter state has x {filt.x_.shape} and P {filt.P_.shape}")
    return filt


def _window(state: dict[str, object], window: Sequence[object] | None) -> list[CheckTerms] | None:
    """Return the learning window of ``state``: its own (format 1) or ``window``, checked."""
    if state["format"] == 1:
        return [CheckTerms.from_json(v) for v in state["window"]]  # type: ignore[attr-defined]
    checks = DriftFilter.window_size(state)
    if window is None:
        return [] if checks == 0 else None  # an empty window is known without loading
    if len(window) != checks:
        raise InputError(
            SOURCE, f"filter state's learning window holds {checks} checks, got {len(window)}"
        )
    return [CheckTerms.from_json(v) for v in window]  # type: ignore[arg-type]
