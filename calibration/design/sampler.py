"""Random contact poses on the plates (Lind 2012, section 2.3) and noisy contacts at them.

A contact pose: the probe centre on a plate's calibration plane at a random
point of its usable extent, the flange z axis (the probe's axis) within a cone
about the inward normal, a random spin about it, solved by batched damped
least-squares inverse kinematics from random seeds, so that different arm
branches (shoulder, elbow, wrist) all occur. Poses outside the joint limits,
near a singularity, where the arm would reach into the plate, or without the
probing procedure's stand-off and clearance configurations are rejected. A
requested pose that no try can place is skipped and counted per plate and
reason (:attr:`ContactPoses.skipped`); only a plate left with no pose at all
is an error. :func:`approachable` filters a pool afterwards, and also drops
the poses whose clearance configuration (where a transit ends; the arm
descends from there) fails the transit planner's own test
(:func:`calibration.design.transit.clear_configurations`). Inverse kinematics
itself is :mod:`calibration.design.ik`; whole synthetic data sets (readings inside
the limits, in chunks) are :mod:`calibration.design.synthetic`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numpy as np

from calibration.design.clearance import arm_points, clear_of_plates
from calibration.design.ik import DEFAULT_CLEARANCE, DEFAULT_STANDOFF, solve_ik, standoff_solutions
from calibration.design.transit import clear_configurations
from calibration.errors import IKFailed, InputError
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.kinematics import chain_state, tcp_along_normals, tcp_pose_jacobian

FLOOR_CLEARANCE = 0.05  # [m] elbow, wrist and flange above the base's mounting plane
SINGULAR_SIGMA = 1e-2  # smallest singular value of the TCP Jacobian a pose may have
# Targets solved at once: 8 seeds each, so about 60 MB of Jacobians and
# temporaries per batch; a pool of any size is sampled batch by batch.
BATCH_TARGETS = 4096

# Why a requested pose was skipped: the furthest check any of its seeds passed
# decides, so "no stand-off" means a contact pose was found but could not be
# approached. In the order of the checks.
SKIP_REASONS = (
    "out of reach",
    "outside the joint limits",
    "arm would touch a plate or the floor",
    "near a singularity",
    "no stand-off",
)
# Why approachable() dropped a pose beyond the sampler's reasons.
UNCLEAR_CLEARANCE = "clearance configuration not clear"


def _no_skips() -> Mapping[str, Mapping[str, int]]:
    return MappingProxyType({})


@dataclass(frozen=True, eq=False)
class ContactPoses:
    """Planned contacts.

    Attributes
    ----------
    plate_index : ndarray, shape (n_poses,), int
    q : ndarray, shape (n_poses, 6)
        Model joint angles with the probe centre on the calibration plane [rad].
    tcp : ndarray, shape (n_poses, 3)
        Probe centre at contact, base frame [m].
    approach : ndarray, shape (n_poses, 3)
        Unit approach direction (the inward plate normal), base frame.
    skipped : mapping of str to mapping of str to int
        Requested poses the sampler could not place, per plate name and
        reason (one of :data:`SKIP_REASONS`, or :data:`UNCLEAR_CLEARANCE`
        after :func:`approachable`): ``{"plate0": {"out of reach": 24}}``.
        Empty when every requested pose was placed. Keyword only.
    in_visiting_order : bool
        True when the order of the poses is the route to drive (the design's
        tour, :func:`calibration.design.tour.in_visiting_order`, a planned-poses
        file); :func:`calibration.probing.procedure.probe_contacts` then keeps it.
        Keyword only.
    """

    plate_index: np.ndarray
    q: np.ndarray
    tcp: np.ndarray
    approach: np.ndarray
    skipped: Mapping[str, Mapping[str, int]] = field(default_factory=_no_skips, kw_only=True)
    in_visiting_order: bool = field(default=False, kw_only=True)

    def __len__(self) -> int:
        return len(self.plate_index)

    @property
    def n_skipped(self) -> int:
        """Return how many requested poses were skipped, over all plates."""
        return sum(sum(reasons.values()) for reasons in self.skipped.values())

    def skipped_summary(self) -> str:
        """Return the skipped poses in words ("" when none), e.g. for the command line.

        ``"skipped 24 of 5000 requested poses: plate0 24 (out of reach 20, no stand-off 4)"``
        """
        if not self.skipped:
            return ""
        parts = []
        for plate, reasons in self.skipped.items():
            why = ", ".join(f"{reason} {count}" for reason, count in reasons.items())
            parts.append(f"{plate} {sum(reasons.values())} ({why})")
        requested = len(self) + self.n_skipped
        return f"skipped {self.n_skipped} of {requested} requested poses: " + "; ".join(parts)


def _clear_of_plates(setup: CellSetup, q: np.ndarray) -> np.ndarray:
    """Return a bool per row of ``q`` (n, 6): no arm point reaches into a plate or the floor."""
    state = chain_state(setup.robot, q)
    points = arm_points(state)
    ok = clear_of_plates(setup, points)
    # The mounting surface (base z = 0): everything beyond the shoulder stays above it.
    (origins, _), (mids, _), (flange, _) = points
    ok &= np.all(origins[:, 2:, 2] > FLOOR_CLEARANCE, axis=1)
    ok &= np.all(mids[:, 1:, 2] > FLOOR_CLEARANCE, axis=1)
    return ok & (flange[:, 0, 2] > FLOOR_CLEARANCE)


def _random_flange_rotations(approach: np.ndarray, cone: float, rng: np.random.Generator):
    """Return flange rotations (n, 3, 3) whose z axis is within ``cone`` of ``approach``."""
    n = len(approach)
    # Uniform on the spherical cap: cos(tilt) uniform in [cos(cone), 1].
    cos_t = rng.uniform(np.cos(cone), 1.0, n)
    sin_t = np.sqrt(1.0 - cos_t**2)
    azimuth = rng.uniform(0, 2 * np.pi, n)
    ref = np.where(np.abs(approach[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    e1 = np.cross(approach, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(approach, e1)
    z = cos_t[:, None] * approach + sin_t[:, None] * (
        np.cos(azimuth)[:, None] * e1 + np.sin(azimuth)[:, None] * e2
    )
    spin = rng.uniform(0, 2 * np.pi, n)
    ref2 = np.where(np.abs(z[:, :1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(z, ref2)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(z, a)
    x = np.cos(spin)[:, None] * a + np.sin(spin)[:, None] * b
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


@dataclass(frozen=True, eq=False)
class _Batch:
    """One batch of targets solved from several seeds each."""

    target: np.ndarray  # (m, 3) probe centres [m]
    q: np.ndarray  # (m, seeds, 6) solutions [rad]
    stage: np.ndarray  # (m, seeds) int: how many of the checks each solution passed


def _solve_batch(
    setup: CellSetup,
    plates: np.ndarray,
    offsets_along: np.ndarray,
    rng: np.random.Generator,
    *,
    cone_deg: float,
    seeds_per_target: int,
    standoffs: tuple[float, ...],
) -> _Batch:
    """Draw a target per slot on its plate and solve it; count the checks each seed passes.

    ``plates`` (m,) the plate of each slot, ``offsets_along`` (m,) the centre's
    distance from the calibration plane [m]. A seed with stage
    ``len(SKIP_REASONS)`` passed every check.
    """
    robot, radius = setup.robot, setup.probe.radius
    m = len(plates)
    normals = np.array([setup.plates[j].normal for j in plates])
    points = np.array([setup.plates[j].point for j in plates])
    uv = [setup.plates[j].axes() for j in plates]
    sizes = np.array([setup.plates[j].size for j in plates]) - 2 * radius
    su, sv = rng.uniform(-0.5, 0.5, (2, m)) * sizes.T
    surface = (
        points
        + su[:, None] * np.array([a for a, _ in uv])
        + sv[:, None] * np.array([b for _, b in uv])
    )
    target = surface + (radius + offsets_along)[:, None] * normals
    rot = _random_flange_rotations(-normals, np.radians(cone_deg), rng)
    reps = seeds_per_target
    seeds = rng.uniform(
        np.maximum(robot.lower, -np.pi), np.minimum(robot.upper, np.pi), (m * reps, 6)
    )
    q, converged = solve_ik(setup, np.repeat(target, reps, 0), np.repeat(rot, reps, 0), seeds)
    stage = converged.astype(int)
    ok = converged & robot.within_limits(q)
    stage += ok
    ok &= _clear_of_plates(setup, q)
    stage += ok
    _, _, jac = tcp_pose_jacobian(robot, q, setup.probe.tcp_in_flange)
    ok &= np.linalg.svd(jac, compute_uv=False)[:, -1] > SINGULAR_SIGMA
    stage += ok
    # Only poses that pass everything else are worth the stand-off solves.
    rows = np.flatnonzero(ok)
    approach = np.repeat(-normals, reps, 0)[rows]
    for distance in standoffs:
        _, reached = standoff_solutions(setup, q[rows], approach, distance)
        ok[rows[~reached]] = False
    stage += ok
    return _Batch(target=target, q=q.reshape(m, reps, 6), stage=stage.reshape(m, reps))


def _approach_checks(
    setup: CellSetup, q: np.ndarray, approach: np.ndarray, standoffs: tuple[float, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Return bools ``reached`` and ``clear`` (n,) for contact poses ``q`` (n, 6) [rad].

    ``reached``: a stand-off configuration at every distance of ``standoffs``
    [m]. ``clear``: the one at the largest distance, the clearance the probing
    transits to, passes :func:`calibration.design.transit.clear_configurations` (False
    where not reached; all True when ``standoffs`` is empty).
    """
    reached = np.ones(len(q), dtype=bool)
    clear = np.ones(len(q), dtype=bool)
    for distance in sorted(standoffs):
        q_off, ok = standoff_solutions(setup, q, approach, distance)
        reached &= ok
    if standoffs:
        clear = reached & clear_configurations(setup, q_off)
    return reached, clear


def _check_sampling_inputs(n: int, cone_deg: float) -> None:
    if n < 1:
        raise InputError("count", f"the number of contact poses must be at least 1, got {n}")
    if not 0.0 <= cone_deg < 80.0:
        raise InputError("cone", f"the tool-axis cone must be in [0, 80) deg, got {cone_deg}")


def sample_contact_poses(
    setup: CellSetup,
    n: int,
    rng: np.random.Generator,
    *,
    cone_deg: float = 25.0,
    height_offsets: np.ndarray | None = None,
    seeds_per_target: int = 8,
    max_rounds: int = 20,
    standoffs: tuple[float, ...] = (DEFAULT_STANDOFF, DEFAULT_CLEARANCE),
    progress: Callable[[int, int], None] | None = None,
) -> ContactPoses:
    """Return up to ``n`` reachable, collision-free random contact poses, spread over the plates.

    Each requested pose gets ``max_rounds`` tries (a new point on its plate and
    new seeds each time). One that none of its tries can place is skipped and
    counted in :attr:`ContactPoses.skipped` with its plate and reason, so the
    result may hold fewer than ``n`` poses; the poses keep the order of the
    requests that were placed.

    Parameters
    ----------
    height_offsets : ndarray, shape (n,), optional
        Distance of each probe centre from its calibration plane along the
        normal [m] (the output noise of synthetic data); zero by default.
    standoffs : tuple of float
        Distances from the calibration plane [m] at which each pose must have
        a stand-off configuration (:func:`calibration.design.ik.standoff_solutions`);
        by default the probing procedure's stand-off and clearance. ``()``
        skips the check (synthetic contacts that are never approached).
    progress : callable, optional
        Called as ``progress(done, n)`` after each batch of the first round
        with the number of requested poses tried so far, and ``(n, n)`` at the
        end (the later rounds retry only the few that failed).

    Raises
    ------
    InputError
        When ``n`` is below 1 or the cone is outside [0, 80) deg.
    IKFailed
        When a plate that was given requested poses gets none (the plate out
        of reach, the cone too wide); the message names the plate.
    """
    _check_sampling_inputs(n, cone_deg)
    offsets_along = np.zeros(n) if height_offsets is None else np.asarray(height_offsets, float)
    plate_of = rng.permutation(np.arange(n) % len(setup.plates))
    q_found = np.full((n, 6), np.nan)
    target_found = np.full((n, 3), np.nan)
    last_stage = np.zeros(n, dtype=int)
    slots = np.arange(n)
    for round_ in range(max_rounds):
        if not slots.size:
            break
        remaining = []
        for lo in range(0, len(slots), BATCH_TARGETS):
            idx = slots[lo : lo + BATCH_TARGETS]
            batch = _solve_batch(
                setup,
                plate_of[idx],
                offsets_along[idx],
                rng,
                cone_deg=cone_deg,
                seeds_per_target=seeds_per_target,
                standoffs=standoffs,
            )
            passed = batch.stage == len(SKIP_REASONS)
            for row, slot in enumerate(idx):
                choices = np.flatnonzero(passed[row])
                if choices.size:
                    pick = choices[rng.integers(choices.size)]
                    q_found[slot], target_found[slot] = batch.q[row, pick], batch.target[row]
                else:
                    last_stage[slot] = int(batch.stage[row].max())
                    remaining.append(int(slot))
            if progress is not None and round_ == 0:
                progress(lo + len(idx), n)
        slots = np.array(remaining, dtype=int)
    if progress is not None:
        progress(n, n)
    return _placed_poses(setup, plate_of, q_found, target_found, slots, last_stage)


def _placed_poses(
    setup: CellSetup,
    plate_of: np.ndarray,
    q_found: np.ndarray,
    target_found: np.ndarray,
    skipped_slots: np.ndarray,
    last_stage: np.ndarray,
) -> ContactPoses:
    """Return the placed poses with the skipped ones counted; refuse a plate left empty."""
    placed = np.ones(len(plate_of), dtype=bool)
    placed[skipped_slots] = False
    requested = np.bincount(plate_of, minlength=len(setup.plates))
    got = np.bincount(plate_of[placed], minlength=len(setup.plates))
    skipped: dict[str, dict[str, int]] = {}
    for slot in skipped_slots:
        name = setup.plates[plate_of[slot]].name
        reason = SKIP_REASONS[last_stage[slot]]
        skipped.setdefault(name, {}).setdefault(reason, 0)
        skipped[name][reason] += 1
    for k, plate in enumerate(setup.plates):
        if requested[k] and not got[k]:
            why = ", ".join(f"{r} {c}" for r, c in skipped[plate.name].items())
            raise IKFailed(
                f"plate {plate.name!r}: none of its {requested[k]} requested contact poses is "
                f"reachable without collision ({why}); check the plate's pose and size, "
                "and the cone angle"
            )
    plate_index = plate_of[placed]
    ordered = {
        name: MappingProxyType(dict(sorted(r.items(), key=_reason_order)))
        for name, r in sorted(skipped.items())
    }
    return ContactPoses(
        plate_index=plate_index,
        q=q_found[placed],
        tcp=target_found[placed],
        approach=-np.array([setup.plates[j].normal for j in plate_index]).reshape(-1, 3),
        skipped=MappingProxyType(ordered),
    )


def approachable(
    setup: CellSetup,
    poses: ContactPoses,
    standoffs: tuple[float, ...] = (DEFAULT_STANDOFF, DEFAULT_CLEARANCE),
) -> ContactPoses:
    """Return the poses that can be approached, the others counted.

    A pose can be approached when it has a stand-off at every distance of
    ``standoffs`` [m] and the one at the largest, its clearance configuration,
    is clear for a transit (:func:`calibration.design.transit.clear_configurations`).
    The stand-off filter of :func:`sample_contact_poses` applied afterwards and
    without retries (a candidate pool needs no replacement for the few it drops, and
    its random stream stays as it was): the dropped poses are added to
    ``skipped`` as "no stand-off" or :data:`UNCLEAR_CLEARANCE`. The
    clearance test is this filter's only (not :func:`sample_contact_poses`'s:
    there it would move the random stream of every seeded pool).

    Raises
    ------
    IKFailed
        When a plate that had poses keeps none; the message names the plate.
    """
    reached, keep = _approach_checks(setup, poses.q, poses.approach, standoffs)
    if keep.all():
        return poses
    skipped = {plate: dict(reasons) for plate, reasons in poses.skipped.items()}
    for k in np.unique(poses.plate_index[~keep]):
        name = setup.plates[k].name
        on_plate = poses.plate_index == k
        dropped = {
            "no stand-off": int(np.sum(~reached & on_plate)),
            UNCLEAR_CLEARANCE: int(np.sum(reached & ~keep & on_plate)),
        }
        reasons = skipped.setdefault(name, {})
        for reason, count in dropped.items():
            if count:
                reasons[reason] = reasons.get(reason, 0) + count
        if not np.any(keep & on_plate):
            why = ", ".join(f"{r} {c}" for r, c in dropped.items() if c)
            raise IKFailed(
                f"plate {name!r}: none of its contact poses can be approached ({why}); "
                "check the plate's pose and size, and the cone angle"
            )
    return ContactPoses(
        plate_index=poses.plate_index[keep],
        q=poses.q[keep],
        tcp=poses.tcp[keep],
        approach=poses.approach[keep],
        skipped=MappingProxyType(
            {
                name: MappingProxyType(dict(sorted(r.items(), key=_reason_order)))
                for name, r in sorted(skipped.items())
            }
        ),
        in_visiting_order=poses.in_visiting_order,
    )


def _reason_order(item: tuple[str, int]) -> int:
    """Return a (reason, count) item's place in the order of the checks, to sort by."""
    return (*SKIP_REASONS, UNCLEAR_CLEARANCE).index(item[0])


def _draw(rng: np.random.Generator, kind: str, level: float, shape: tuple[int, ...]):
    if kind == "uniform":
        return rng.uniform(-level, level, shape)
    if kind == "gauss":
        return rng.normal(0.0, level, shape)
    raise ValueError(f"noise must be 'uniform' or 'gauss', got {kind!r}")


def lift_off_planes(setup: CellSetup, poses: ContactPoses, heights: np.ndarray) -> np.ndarray:
    """Return joint angles (n, 6) that put each probe centre ``heights`` (n,) [m] off its plane.

    Newton on the scalar height constraint with the minimum-norm joint step,
    starting from the poses (which lie on the planes); converges to 1e-13 m.
    """
    normals = np.array([setup.plates[k].normal for k in poses.plate_index])
    target = np.array(
        [setup.plates[k].plane_height(setup.probe.radius) for k in poses.plate_index]
    ) + np.asarray(heights, float)
    q = poses.q.copy()
    for _ in range(8):
        tcp, rows = tcp_along_normals(setup.robot, q, setup.probe.tcp_in_flange, normals)
        err = np.einsum("ij,ij->i", normals, tcp) - target
        if np.max(np.abs(err)) < 1e-13:
            break
        q -= rows * (err / np.einsum("ij,ij->i", rows, rows))[:, None]
    return q


def contacts_from_poses(
    setup: CellSetup,
    poses: ContactPoses,
    true_offsets: np.ndarray,
    rng: np.random.Generator,
    *,
    q_noise: float = 0.0,
    p_noise: float = 0.0,
    noise: Literal["uniform", "gauss"] = "uniform",
) -> ContactSamples:
    """Return noisy contacts at ``poses`` with known truth (Lind's noise model).

    Output noise along the plate normal (the probe centre stops ``e`` off the
    calibration plane), input noise on every joint reading. ``q_noise`` [rad]
    and ``p_noise`` [m] are half-widths for ``"uniform"`` and standard
    deviations for ``"gauss"``. Readings follow
    ``q_read = q_true - true_offsets + noise``.
    """
    true_offsets = np.asarray(true_offsets, float)
    if true_offsets.shape != (6,):
        raise ValueError(f"true_offsets must have shape (6,), got {true_offsets.shape}")
    if q_noise < 0 or p_noise < 0:
        raise ValueError("noise levels must be non-negative")
    n = len(poses)
    heights = _draw(rng, noise, p_noise, (n,))
    q_true = lift_off_planes(setup, poses, heights) if p_noise > 0 else poses.q
    q_read = q_true - true_offsets + _draw(rng, noise, q_noise, (n, 6))
    return ContactSamples(plate_index=poses.plate_index.copy(), q_read=q_read)


def poses_from_joints(setup: CellSetup, plate_index: np.ndarray, q: np.ndarray) -> ContactPoses:
    """Return contact poses for given nominal joint configurations (n, 6) [rad].

    The form of a poses CSV (``plane,q1..q6``: the model configuration at
    contact) read back for probing. The file's order is the route to drive
    (``zerocal plan`` writes the design's tour): ``in_visiting_order``.
    """
    tcp = chain_state(setup.robot, q).point(setup.probe.tcp_in_flange)
    normals = np.array([setup.plates[k].normal for k in plate_index])
    return ContactPoses(
        plate_index=np.asarray(plate_index),
        q=np.asarray(q),
        tcp=tcp,
        approach=-normals,
        in_visiting_order=True,
    )
