"""Synthetic contact sets with known truth, as ``zerocal synth`` writes them.

Random poses (:func:`calibration.design.sampler.sample_contact_poses`) with Lind's
noise model (:func:`calibration.design.sampler.contacts_from_poses`), and two things a
file of readings must have that the poses alone do not guarantee: every
reading lies inside the joint limits (the controller reports nothing else, and
``solve`` refuses anything else), and any count can be generated in bounded
memory, chunk by chunk, as the file is written.

Why readings leave the limits otherwise: inverse kinematics wraps the model
angles into [-pi, pi), so on an arm whose joints are limited to +-pi (UR's
"joint limited" descriptions) a wrist at -3.138 rad read as
``q_model - offsets + noise`` lands at -3.146, outside.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Literal

import numpy as np

from calibration.design.sampler import ContactPoses, contacts_from_poses, sample_contact_poses
from calibration.errors import IKFailed
from calibration.io.samples import ContactSamples
from calibration.io.setup import CellSetup
from calibration.models.robots import RobotModel

# Contacts generated (and written) at a time by ``synthesize_chunks``: the pose
# sampler's batched IK holds ~8 seeds x 6 x 6 Jacobians per contact, so a chunk
# of 10,000 peaks at a few hundred MB whatever the total count.
SYNTH_CHUNK = 10_000


def _turn_into_limits(
    robot: RobotModel, poses: ContactPoses, samples: ContactSamples
) -> tuple[ContactPoses, ContactSamples, np.ndarray]:
    """Return poses and samples with joints turned a full turn where that keeps them valid.

    A revolute joint turned by 2 pi is the same arm pose, read one turn further
    on: where a reading (``q_model - offsets + noise``) falls outside the joint
    limits but the reading and the model angle one turn on both lie inside, that
    is what the controller would report. The bool per row says whether the row
    is now inside the limits; the others are poses the controller cannot reach
    with these offsets (a joint near its limit, pushed past it by the offset or
    the noise).
    """
    q_read, q = samples.q_read.copy(), poses.q.copy()
    lower, upper = robot.lower, robot.upper
    for turn in (2 * np.pi, -2 * np.pi):
        outside = (q_read < lower) | (q_read > upper)
        read_on, q_on = q_read + turn, q + turn
        fits = (read_on >= lower) & (read_on <= upper) & (q_on >= lower) & (q_on <= upper)
        fix = outside & fits
        q_read[fix], q[fix] = read_on[fix], q_on[fix]
    inside = robot.within_limits(q_read) & robot.within_limits(q)
    turned = ContactPoses(
        plate_index=poses.plate_index, q=q, tcp=poses.tcp, approach=poses.approach
    )
    return turned, ContactSamples(plate_index=samples.plate_index, q_read=q_read), inside


def _rows_of_poses(poses: ContactPoses, rows: np.ndarray) -> ContactPoses:
    return ContactPoses(
        plate_index=poses.plate_index[rows],
        q=poses.q[rows],
        tcp=poses.tcp[rows],
        approach=poses.approach[rows],
    )


def synthesize(
    setup: CellSetup,
    n: int,
    true_offsets: np.ndarray,
    rng: np.random.Generator,
    *,
    q_noise: float = 0.0,
    p_noise: float = 0.0,
    noise: Literal["uniform", "gauss"] = "uniform",
    cone_deg: float = 25.0,
    max_rounds: int = 20,
) -> tuple[ContactSamples, ContactPoses]:
    """Return ``n`` noisy synthetic contacts at random poses, and the poses.

    See :func:`contacts_from_poses` for the noise model. Every reading lies
    inside the robot's joint limits, as a controller's would (what ``solve``
    checks): a joint is read one turn on where that is inside, and a pose the
    controller cannot reach with these offsets is drawn again.

    Raises
    ------
    IKFailed
        When too few poses are reachable, or too few readings can lie inside
        the limits with ``true_offsets`` after ``max_rounds`` draws.
    """
    poses_parts: list[ContactPoses] = []
    samples_parts: list[ContactSamples] = []
    missing = n
    for _ in range(max_rounds):
        try:
            drawn = sample_contact_poses(setup, missing, rng, cone_deg=cone_deg)
        except IKFailed as exc:
            if missing == n:
                raise
            # Some contacts were placed, and the rest cannot be: say both counts.
            raise IKFailed(
                f"only {n - missing} of {n} synthetic contacts could be placed; the rest are "
                f"out of reach: {exc}"
            ) from exc
        samples = contacts_from_poses(
            setup, drawn, true_offsets, rng, q_noise=q_noise, p_noise=p_noise, noise=noise
        )
        drawn, samples, inside = _turn_into_limits(setup.robot, drawn, samples)
        rows = np.flatnonzero(inside)
        poses_parts.append(_rows_of_poses(drawn, rows))
        samples_parts.append(samples.subset(rows))
        missing -= rows.size
        if missing == 0:
            break
    if missing:
        raise IKFailed(
            f"only {n - missing} of {n} synthetic contacts have joint readings inside the "
            f"limits of {setup.robot.name} with these true offsets; smaller offsets or "
            "wider limits"
        )
    if len(samples_parts) == 1:
        return samples_parts[0], poses_parts[0]
    return (
        ContactSamples(
            plate_index=np.concatenate([s.plate_index for s in samples_parts]),
            q_read=np.concatenate([s.q_read for s in samples_parts]),
        ),
        ContactPoses(
            plate_index=np.concatenate([p.plate_index for p in poses_parts]),
            q=np.concatenate([p.q for p in poses_parts]),
            tcp=np.concatenate([p.tcp for p in poses_parts]),
            approach=np.concatenate([p.approach for p in poses_parts]),
        ),
    )


def synthesize_chunks(
    setup: CellSetup,
    n: int,
    true_offsets: np.ndarray,
    rng: np.random.Generator,
    *,
    chunk: int = SYNTH_CHUNK,
    q_noise: float = 0.0,
    p_noise: float = 0.0,
    noise: Literal["uniform", "gauss"] = "uniform",
    cone_deg: float = 25.0,
) -> Iterator[ContactSamples]:
    """Yield ``n`` synthetic contacts as :func:`synthesize` does, ``chunk`` at a time.

    Memory stays bounded by the chunk whatever ``n`` (a million contacts are
    written as they are generated). With ``n <= chunk`` the one chunk equals
    ``synthesize(setup, n, ...)`` for the same generator state.
    """
    if chunk < 1:
        raise ValueError(f"chunk must be at least 1, got {chunk}")
    for start in range(0, n, chunk):
        samples, _ = synthesize(
            setup,
            min(chunk, n - start),
            true_offsets,
            rng,
            q_noise=q_noise,
            p_noise=p_noise,
            noise=noise,
            cone_deg=cone_deg,
        )
        yield samples
