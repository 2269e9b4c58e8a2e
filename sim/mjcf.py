"""The MuJoCo model of the emulated cell, built from the same ``RobotModel`` the solver uses.

One source of truth: the arm's bodies are the chain frames of
:class:`calibration.models.robots.RobotModel`, a body per joint placed by
``joint_in_parent`` with a hinge about ``joint_axes``, so that without link
or frame errors the site ``tcp`` sits exactly where
:func:`calibration.models.kinematics.tcp_positions` puts the probe centre for
the same angles.

Where the hidden joint offsets live: *not* in the placements. A motor hinge's
``qpos`` is the model angle of the real arm, ``q_true = q_read + offsets``; the
emulator reports ``q_read = qpos - offsets``. This keeps the MJCF free of the
truth (it can be shown to anyone), lets the offsets drift with time without
recompiling, and makes the tip test direct: at ``qpos = q_true`` the tip equals
the nominal model at ``q_true``. Unmodelled link-length errors, when asked for,
and the errors of the seven fixed placements (``frame_errors``, as
:func:`calibration.models.frames.with_frame_errors` applies them) are baked
into the placements: they are part of the physical arm. So are the plates'
true poses (:class:`PlateError`): each plate's geom is where the plate really
is, which may differ from where the setup says it is.

The model is built with ``mujoco.MjSpec``, not by writing MJCF text: names
from the user's files (plates, robot, obstacles) are values, never markup, so
a plate called ``a"b<&'`` cannot break or inject into the model, and numbers
go in as doubles without a text round trip. The robot (:func:`robot_spec`)
and the scene (:func:`cell_spec`: table, plates, obstacles) are separate
builders; the cell's spec holds both. Everything is addressed by name: joints
carry the model's joint names, sensors are ``ft_force``/``ft_torque`` on the
site ``ft_sensor`` at the flange, sites ``flange`` and ``tcp``, each plate's
geom is :func:`plate_geom_name` of its name. ``cell_spec(...).to_xml()`` gives
the MJCF to look at.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from calibration.io.setup import CellSetup, Plate, Probe
from calibration.models.frames import placements, twist_transform, with_frame_errors
from calibration.models.robots import N_JOINTS, RobotModel

FT_SITE = "ft_sensor"
FT_FORCE = "ft_force"
FT_TORQUE = "ft_torque"
TCP_SITE = "tcp"
FLANGE_SITE = "flange"
PROBE_BODY = "probe"
PLATE_PREFIX = "plate:"
FAULT_OBSTACLE = "fault_obstacle"
PLATE_THICKNESS = 0.01  # [m]
# Sliding, torsional, rolling friction of probe-scene contacts: a polished steel
# ball on a steel or granite plate (MuJoCo's default sliding friction is 1).
FRICTION = (0.2, 0.005, 0.0001)
# UR5 link masses from UR's published dynamics parameters [kg]: shoulder, upper
# arm, forearm, wrist 1-3. Used for any model; they only set realistic inertia.
LINK_MASSES = (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)
LINK_RADII = (0.06, 0.054, 0.045, 0.04, 0.04, 0.035)  # [m] capsule radii
TORQUE_LIMITS = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # [N m], UR5 joint sizes
# Position servo per joint: stiffness [N m/rad], damping [N m s/rad], reflected
# rotor inertia [kg m^2]. Kept moderate so that the effective mass at the tip
# (what sets the impact force at contact) is a few kg, as on a UR5's wrist.
SERVO_KP = (3.0e4, 3.0e4, 1.5e4, 3.0e3, 3.0e3, 3.0e3)
SERVO_KV = (500.0, 600.0, 250.0, 20.0, 20.0, 20.0)
ARMATURE = (0.1, 0.1, 0.05, 0.01, 0.01, 0.01)
# Joint compliance behind the encoders: torsional stiffness of the gear and
# bearing [N m/rad] (harmonic drives of this size; the default of
# SceneOptions.joint_stiffness) and heavy damping that keeps the 1 ms explicit
# spring stable. Damping is kept proportional to the stiffness (the same time
# constant, 5-10 ms), so that another stiffness is as stable as these.
COMPLIANCE_STIFFNESS = (2.0e5, 2.0e5, 1.0e5, 2.0e4, 2.0e4, 2.0e4)
COMPLIANCE_DAMPING = (2.0e3, 2.0e3, 1.0e3, 100.0, 100.0, 100.0)
COMPLIANCE_SUFFIX = "_compliance"


@dataclass(frozen=True)
class Obstacle:
    """A fixed box in the scene, base frame.

    Attributes
    ----------
    name : str
    center : tuple of 3 floats, [m]
    half_size : tuple of 3 floats, [m]
    quat : tuple of 4 floats
        Orientation (w, x, y, z) of the box axes in the base frame.
    """

    name: str
    center: tuple[float, float, float]
    half_size: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PlateError:
    """Where a plate really is, against where the setup says: a shift and a tilt.

    Attributes
    ----------
    name : str
        The setup's name of the plate.
    shift : float
        Displacement of the surface along the setup's normal [m].
    tilt : tuple of 2 floats
        Rotation [rad] about the plate's in-plane axes ``u`` and ``v``
        (:meth:`calibration.io.setup.Plate.axes`), a rotation vector
        ``tilt[0] u + tilt[1] v`` about the shifted point.
    """

    name: str
    shift: float = 0.0
    tilt: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class SceneOptions:
    """Physics choices of the scene.

    Attributes
    ----------
    timestep : float
        Physics step [s]; 1 ms (ECOSYSTEM.md).
    contact_solref : tuple of 2 floats
        MuJoCo ``solref`` (time constant [s], damping ratio) of probe-scene
        contacts. ``(0.002, 1)``, twice the timestep, is the stiffest advised:
        about 0.6 um of penetration at 5 N. MuJoCo's default ``(0.02, 1)`` is
        soft (about 53 um at 5 N).
    link_errors : tuple of 6 floats, or None
        Unmodelled change of each link's length [m]: joint i+1's placement in
        joint i's frame (the flange for i = 5) is lengthened along itself.
    frame_errors : tuple of 7 tuples of 6 floats, or None
        Unmodelled error of each fixed placement (base to joint 1, joint i to
        joint i+1, joint 6 to the flange), rows ``[dx, dy, dz, rx, ry, rz]``
        [m, rad] post-multiplied onto the placement after ``link_errors``:
        ``T = T_nominal * exp(row)`` (:mod:`calibration.models.frames`).
    compliance : bool
        A spring hinge after each motor hinge, invisible to the encoder.
    joint_stiffness : tuple of 6 floats
        Torsional stiffness of each compliance spring [N m/rad], used when
        ``compliance`` is on.
    plate_errors : tuple of PlateError
        Plates that are not where the setup says; the others are.
    obstacles : tuple of Obstacle
    table_height : float
        Height of the table top below the base [m] (the base stands on it).
    """

    timestep: float = 0.001
    contact_solref: tuple[float, float] = (0.002, 1.0)
    link_errors: tuple[float, ...] | None = None
    frame_errors: tuple[tuple[float, ...], ...] | None = None
    compliance: bool = False
    joint_stiffness: tuple[float, ...] = COMPLIANCE_STIFFNESS
    plate_errors: tuple[PlateError, ...] = field(default=())
    obstacles: tuple[Obstacle, ...] = field(default=())
    table_height: float = 0.0


def _quat(rotation: np.ndarray) -> np.ndarray:
    """Return the unit quaternion (w, x, y, z) of a rotation matrix, shape (3, 3)."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).ravel())
    return quat


def true_model(
    model: RobotModel,
    link_errors: tuple[float, ...] | None,
    frame_errors: tuple[tuple[float, ...], ...] | None = None,
) -> RobotModel:
    """Return the physical arm's kinematic model: ``model`` with its hidden errors.

    ``link_errors`` [m], shape (6,): link i (from joint i to joint i+1, the
    flange for the last) grows by that length along its own direction. Then
    ``frame_errors`` [m, rad], shape (7, 6): each placement is post-multiplied
    by the exp of its row (:func:`calibration.models.frames.with_frame_errors`).
    """
    if link_errors is not None:
        errors = np.asarray(link_errors, dtype=float)
        if errors.shape != (N_JOINTS,):
            raise ValueError(f"link_errors must have shape (6,), got {errors.shape}")
        lengthened = placements(model).copy()
        for i in range(N_JOINTS):
            offset = lengthened[i + 1][:3, 3]
            length = float(np.linalg.norm(offset))
            if length > 1e-9:
                lengthened[i + 1][:3, 3] = offset * (1.0 + errors[i] / length)
        model = replace(
            model,
            joint_in_parent=lengthened[:N_JOINTS],
            flange_in_last=lengthened[N_JOINTS],
            dh=None,
        )
    if frame_errors is not None:
        model = with_frame_errors(model, np.asarray(frame_errors, dtype=float))
    return model


def true_placements(
    model: RobotModel,
    link_errors: tuple[float, ...] | None,
    frame_errors: tuple[tuple[float, ...], ...] | None = None,
) -> np.ndarray:
    """Return the physical arm's placements, shape (7, 4, 4): 6 joints then the flange.

    See :func:`true_model` for the errors.
    """
    return placements(true_model(model, link_errors, frame_errors))


def _collides(geom: mujoco.MjsGeom, solref: tuple[float, float]) -> None:
    """Make ``geom`` a contact surface of the probe-scene kind."""
    geom.contype = geom.conaffinity = 1
    geom.condim = 3
    geom.friction = FRICTION
    geom.solref = solref


def _visual_only(geom: mujoco.MjsGeom) -> None:
    geom.contype = geom.conaffinity = 0


def _new_spec(name: str) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.modelname = name
    spec.compiler.degree = False  # angles in radians (MjSpec's default is degrees)
    return spec


def robot_spec(model: RobotModel, probe: Probe, options: SceneOptions) -> mujoco.MjSpec:
    """Return the spec of the arm alone, with its probe, sensors and servos (no scene)."""
    spec = _new_spec(model.name)
    _add_robot(spec, model, probe, options)
    return spec


def _add_robot(spec: mujoco.MjSpec, model: RobotModel, probe: Probe, options: SceneOptions) -> None:
    """Add the arm on its base at the world origin, its servos and its wrist sensor."""
    chain = true_placements(model, options.link_errors, options.frame_errors)
    base = spec.worldbody.add_body(name="base")
    geom = base.add_geom(
        name="base_geom",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.075, 0.04, 0.0],
        pos=[0.0, 0.0, 0.04],
        mass=4.0,
        rgba=[0.3, 0.3, 0.35, 1.0],
    )
    _visual_only(geom)
    parent = base
    for i in range(N_JOINTS):
        parent = _add_link(parent, model, i, chain, options)
    flange = chain[N_JOINTS]
    parent.add_site(
        name=FLANGE_SITE, pos=flange[:3, 3], quat=_quat(flange[:3, :3]), size=[0.005, 0, 0]
    )
    _add_probe(parent, probe, flange, options.contact_solref)
    for i, name in enumerate(model.joint_names):
        servo = spec.add_actuator(
            name=f"{name}_servo",
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            forcerange=[-TORQUE_LIMITS[i], TORQUE_LIMITS[i]],
        )
        servo.set_to_position(kp=SERVO_KP[i], kv=SERVO_KV[i])
    for name, kind in (
        (FT_FORCE, mujoco.mjtSensor.mjSENS_FORCE),
        (FT_TORQUE, mujoco.mjtSensor.mjSENS_TORQUE),
    ):
        spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=FT_SITE)


def _add_link(
    parent: mujoco.MjsBody, model: RobotModel, i: int, chain: np.ndarray, options: SceneOptions
) -> mujoco.MjsBody:
    """Add link ``i + 1``: its body, motor hinge, optional compliance hinge and capsule."""
    placement = chain[i]
    body = parent.add_body(
        name=f"link{i + 1}", pos=placement[:3, 3], quat=_quat(placement[:3, :3]), gravcomp=1.0
    )
    name, axis = model.joint_names[i], model.joint_axes[i]
    body.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=axis,
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        range=[model.lower[i], model.upper[i]],
        armature=ARMATURE[i],
    )
    if options.compliance:
        stiffness = float(options.joint_stiffness[i])
        body.add_joint(
            name=name + COMPLIANCE_SUFFIX,
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=axis,
            stiffness=stiffness,
            damping=COMPLIANCE_DAMPING[i] * stiffness / COMPLIANCE_STIFFNESS[i],
        )
    tip = chain[i + 1][:3, 3]
    geom = body.add_geom(name=f"link{i + 1}_geom", mass=LINK_MASSES[i], rgba=[0.6, 0.65, 0.7, 1.0])
    _visual_only(geom)
    if np.linalg.norm(tip) < 1e-3:  # the next joint sits here: a sphere, not a capsule
        geom.type, geom.size = mujoco.mjtGeom.mjGEOM_SPHERE, [LINK_RADII[i], 0.0, 0.0]
    else:
        geom.type, geom.size = mujoco.mjtGeom.mjGEOM_CAPSULE, [LINK_RADII[i], 0.0, 0.0]
        geom.fromto = [0.0, 0.0, 0.0, *tip]
    return body


def _add_probe(
    parent: mujoco.MjsBody, probe: Probe, flange: np.ndarray, solref: tuple[float, float]
) -> None:
    """Add the probe body: shaft plus hemispherical tip, the FT site at the flange."""
    tcp = np.asarray(probe.tcp_in_flange, dtype=float)
    radius = float(probe.radius)
    body = parent.add_body(
        name=PROBE_BODY, pos=flange[:3, 3], quat=_quat(flange[:3, :3]), gravcomp=1.0
    )
    body.add_site(name=FT_SITE, size=[0.01, 0.0, 0.0])
    shaft = body.add_geom(
        name="probe_shaft",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[0.0, 0.0, 0.0, *tcp],
        size=[min(0.6 * radius, 0.006), 0.0, 0.0],
        mass=0.10,
        rgba=[0.8, 0.8, 0.8, 1.0],
    )
    tip = body.add_geom(
        name="probe_tip",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        pos=tcp,
        size=[radius, 0.0, 0.0],
        mass=0.05,
        rgba=[0.9, 0.2, 0.2, 1.0],
    )
    for geom in (shaft, tip):
        _collides(geom, solref)
    body.add_site(name=TCP_SITE, pos=tcp, size=[0.002, 0.0, 0.0])


def plate_geom_name(name: str) -> str:
    """Return the MuJoCo geom name of the plate called ``name`` in the setup."""
    return PLATE_PREFIX + name


def _plate_frame(plate: Plate, error: PlateError | None) -> tuple[np.ndarray, np.ndarray]:
    """Return the plate's true rotation (3, 3) (columns u, v, normal) and surface point (3,)."""
    u, v = plate.axes()
    rotation = np.column_stack([u, v, plate.normal])
    if error is None:
        return rotation, plate.point
    tilt = twist_transform(np.array([0.0, 0.0, 0.0, *error.tilt, 0.0]))[:3, :3]
    return rotation @ tilt, plate.point + error.shift * plate.normal


def true_plates(setup: CellSetup, options: SceneOptions) -> tuple[Plate, ...]:
    """Return the setup's plates where they really are (``options.plate_errors`` applied).

    Raises
    ------
    ValueError
        When a plate error names a plate the setup does not have.
    """
    errors = _plate_errors(setup, options)
    out = []
    for plate in setup.plates:
        rotation, point = _plate_frame(plate, errors.get(plate.name))
        out.append(replace(plate, point=point, normal=rotation[:, 2]))
    return tuple(out)


def _plate_errors(setup: CellSetup, options: SceneOptions) -> dict[str, PlateError]:
    errors = {error.name: error for error in options.plate_errors}
    unknown = sorted(set(errors) - set(setup.plate_names))
    if unknown:
        raise ValueError(f"plate errors name plates the setup does not have: {unknown}")
    return errors


def _add_plate(
    world: mujoco.MjsBody, plate: Plate, error: PlateError | None, solref: tuple[float, float]
) -> None:
    """Add a plate as a thin box whose top face is the plate's true surface."""
    rotation, point = _plate_frame(plate, error)
    geom = world.add_geom(
        name=plate_geom_name(plate.name),
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=point - rotation[:, 2] * (PLATE_THICKNESS / 2),
        quat=_quat(rotation),
        size=[plate.size[0] / 2, plate.size[1] / 2, PLATE_THICKNESS / 2],
        rgba=[0.2, 0.5, 0.8, 1.0],
    )
    _collides(geom, solref)


def cell_spec(setup: CellSetup, options: SceneOptions) -> mujoco.MjSpec:
    """Return the spec of the cell: table, plates, obstacles, a parked fault obstacle, the arm.

    The plates are where they really are (``options.plate_errors``), which is
    where the setup says unless an error is given for them.
    """
    spec = _new_spec("zerocal_cell")
    spec.option.timestep = options.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, -9.81]
    # The arm goes into the same spec (attaching a separate one would prefix its
    # names), first, so that its bodies and geoms keep the lowest ids.
    _add_robot(spec, setup.robot, setup.probe, options)
    world, solref = spec.worldbody, options.contact_solref
    table = world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=[0.0, 0.0, -options.table_height - 0.025],
        size=[1.0, 1.0, 0.025],
        rgba=[0.5, 0.45, 0.4, 1.0],
    )
    _collides(table, solref)
    plate_errors = _plate_errors(setup, options)
    for plate in setup.plates:
        _add_plate(world, plate, plate_errors.get(plate.name), solref)
    for obstacle in options.obstacles:
        geom = world.add_geom(
            name=obstacle.name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=obstacle.center,
            quat=obstacle.quat,
            size=obstacle.half_size,
            rgba=[0.8, 0.6, 0.1, 1.0],
        )
        _collides(geom, solref)
    # A mocap box kept far away and non-colliding until a fault places it.
    parked = world.add_body(name=FAULT_OBSTACLE, mocap=True, pos=[0.0, 0.0, -10.0])
    geom = parked.add_geom(
        name=FAULT_OBSTACLE,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.01, 0.01, 0.01],
        rgba=[0.9, 0.1, 0.9, 1.0],
    )
    _collides(geom, solref)
    _visual_only(geom)
    return spec


def build_model(setup: CellSetup, options: SceneOptions) -> mujoco.MjModel:
    """Return the compiled MuJoCo model of the cell (the scene and the arm)."""
    return cell_spec(setup, options).compile()
