"""Transit between poses: joint-space paths clear of the plates and the floor.

Pure functions of the nominal model used by :mod:`calibration.probing.procedure` to move
from one pose's clearance configuration to the next: a direct joint-space line
when it is clear, else through a raised via configuration.
"""

from __future__ import annotations

import numpy as np

from calibration.design.clearance import TIP_MARGIN, arm_points, clear_of_plates
from calibration.design.ik import standoff_solutions
from calibration.io.setup import CellSetup
from calibration.models.kinematics import chain_state

NEAR_TOLERANCE = 1e-5  # [m] a joint move to just above a surface may end this much lower
FLOOR_HEIGHT = 0.0  # [m] the mounting surface, base z = 0
PATH_RESOLUTION = 0.02  # [rad] joint-space spacing of the checked path samples


def clear_configurations(setup: CellSetup, q: np.ndarray) -> np.ndarray:
    """Return a bool per model configuration of ``q`` (n, 6) [rad]: clear for a transit.

    Joint origins, link midpoints, flange and probe tip against every plate's
    slab (its extent plus margin, from its surface down) and the flange and
    probe against the floor. The test :func:`path_is_clear` applies along a
    path, and the sampler to a pose's clearance configuration (a pose whose
    clearance fails it can never be reached by a transit).
    """
    state = chain_state(setup.robot, q)
    flange = state.flange2base[:, None, :3, 3]
    tip = state.point(setup.probe.tcp_in_flange)[:, None]
    radius = setup.probe.radius
    ok = clear_of_plates(setup, [*arm_points(state), (tip, radius + TIP_MARGIN)])
    low = np.concatenate([flange[..., 2], tip[..., 2] - radius], axis=1)
    return ok & np.all(low > FLOOR_HEIGHT + TIP_MARGIN, axis=1)


def path_is_clear(setup: CellSetup, q_from: np.ndarray, q_to: np.ndarray) -> bool:
    """Return True when the joint-space line between two model configurations (6,) is clear.

    Samples the line every :data:`PATH_RESOLUTION` and applies
    :func:`clear_configurations` to every sample.
    """
    span = float(np.max(np.abs(q_to - q_from)))
    count = max(2, int(np.ceil(span / PATH_RESOLUTION)) + 1)
    q = q_from + np.linspace(0.0, 1.0, count)[:, None] * (q_to - q_from)
    return bool(np.all(clear_configurations(setup, q)))


def lowest_height(
    setup: CellSetup, q_from: np.ndarray, q_to: np.ndarray, plate: int, points: int = 32
) -> float:
    """Return the TCP's lowest height [m] above ``plate``'s expected plane on a joint line.

    The joint-space line between model configurations ``q_from`` and ``q_to``
    (6,) sampled at ``points`` configurations: a joint move near a plate
    bends off the straight TCP line by the arm's curvature, and this says
    whether it dips below where it ends.
    """
    q = q_from + np.linspace(0.0, 1.0, points)[:, None] * (q_to - q_from)
    tip = chain_state(setup.robot, q).point(setup.probe.tcp_in_flange)
    p = setup.plates[plate]
    return float(np.min(tip @ p.normal) - p.plane_height(setup.probe.radius))


def near_surface(
    setup: CellSetup,
    q_contact: np.ndarray,
    approach: np.ndarray,
    q_from: np.ndarray,
    plate: int,
    height: float,
) -> np.ndarray | None:
    """Return model angles (6,) ``height`` [m] back from a contact, reached by a joint move.

    The TCP ``height`` back along ``-approach`` (3,) from the contact pose
    ``q_contact`` (6,) with its orientation (:func:`calibration.design.ik.standoff_solutions`),
    the joints nearest ``q_from`` (6,). None when it has no solution inside the
    limits or the joint line from ``q_from`` dips below ``height`` above
    ``plate``'s expected plane on the way (:func:`lowest_height`).
    """
    q_near, reached = standoff_solutions(setup, q_contact[None], approach[None], height)
    q_near = nearest_equivalent(q_near[0], q_from, setup.robot.lower, setup.robot.upper)
    if not (reached[0] and setup.robot.within_limits(q_near[None])[0]):
        return None
    if lowest_height(setup, q_from, q_near, plate) < height - NEAR_TOLERANCE:
        return None
    return q_near


def equivalents(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> list[np.ndarray]:
    """Return, per joint, the values ``q_j + 2 pi k`` (same pose) inside the limits."""
    turns = 2 * np.pi * np.arange(-2, 3)
    return [
        (q[j] + turns)[(q[j] + turns >= lower[j]) & (q[j] + turns <= upper[j])]
        for j in range(len(q))
    ]


def nearest_equivalent(q: np.ndarray, ref: np.ndarray, lower: np.ndarray, upper: np.ndarray):
    """Return the configuration equal to ``q`` (6,) as a pose whose joints are nearest ``ref``."""
    options = equivalents(q, lower, upper)
    return np.array(
        [
            o[np.argmin(np.abs(o - r))] if o.size else qj
            for o, r, qj in zip(options, ref, q, strict=True)
        ]
    )


def _goals(q_from: np.ndarray, q_to: np.ndarray, lower, upper) -> list[np.ndarray]:
    """Return ``q_to``'s equivalent configurations, nearest ``q_from`` first (at most 12)."""
    nearest = nearest_equivalent(q_to, q_from, lower, upper)
    options = equivalents(q_to, lower, upper)
    goals = [nearest]
    for j in (1, 0, 3):  # shoulder lift, base, wrist 1: the joints whose turn sweeps widest
        for value in options[j]:
            for goal in list(goals):
                if value != goal[j]:
                    variant = goal.copy()
                    variant[j] = value
                    goals.append(variant)
    goals.sort(key=lambda g: float(np.max(np.abs(g - q_from))))
    return goals[:12]


def _raised(q_from: np.ndarray, goal: np.ndarray, lower, upper) -> list[np.ndarray]:
    """Return via configurations with the upper arm up, base and wrist from either end."""
    vias = []
    middle = 0.5 * (q_from + goal)
    for base in (q_from[0], goal[0]):
        for elbow in (0.0, np.pi / 2, -np.pi / 2):
            for wrist in (q_from[3:], goal[3:]):
                arm = nearest_equivalent(
                    np.array([base, -np.pi / 2, elbow]), middle[:3], lower[:3], upper[:3]
                )
                vias.append(np.concatenate([arm, wrist]))
    vias.sort(key=lambda v: float(np.max(np.abs(v - q_from)) + np.max(np.abs(goal - v))))
    return vias


def transit(setup: CellSetup, q_from: np.ndarray, q_to: np.ndarray) -> list[np.ndarray] | None:
    """Return joint waypoints (model angles, each (6,)) from ``q_from`` to ``q_to``, clear.

    Direct when a joint-space line is clear, else through one raised via
    configuration (upper arm up, base and wrist of either end). The last
    waypoint is ``q_to`` or a configuration of the same pose with some joints
    turned by whole turns (joints with a range over 2 pi): the caller must
    carry that shift on to the poses that follow. None when nothing is clear.
    """
    lower, upper = setup.robot.lower, setup.robot.upper
    goals = _goals(q_from, q_to, lower, upper)
    for goal in goals:
        if path_is_clear(setup, q_from, goal):
            return [goal]
    for goal in goals[:4]:
        for via in _raised(q_from, goal, lower, upper):
            if path_is_clear(setup, q_from, via) and path_is_clear(setup, via, goal):
                return [via, goal]
    return None
