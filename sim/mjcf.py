"""MJCF of the emulated cell, generated from the same ``RobotModel`` the solver uses.

One source of truth: the arm's bodies are the chain frames of
:class:`calibration.robots.RobotModel`, a body per joint placed by
``joint_in_parent`` with a hinge about ``joint_axes``, so that at zero link
errors the site ``tcp`` sits exactly where :func:`calibration.kinematics.tcp_positions`
puts the probe centre for the same angles.

Where the hidden joint offsets live: *not* in the placements. A motor hinge's
``qpos`` is the model angle of the real arm, ``q_true = q_read + offsets``; the
emulator reports ``q_read = qpos - offsets``. This keeps the MJCF free of the
truth (it can be shown to anyone), lets the offsets drift with time without
recompiling, and makes the tip test direct: at ``qpos = q_true`` the tip equals
the nominal model at ``q_true``. Unmodelled link-length errors, when asked for,
are baked into the placements: they are part of the physical arm.

The robot (``robot.xml``) and the scene (plates, table, obstacles) are separate
documents; the scene includes the robot. Everything is addressed by name:
joints carry the model's joint names, sensors are ``ft_force``/``ft_torque`` on
the site ``ft_sensor`` at the flange, sites ``flange`` and ``tcp``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from calibration.robots import N_JOINTS, RobotModel
from calibration.setup import CellSetup, Plate, Probe

ROBOT_FILE = "robot.xml"
FT_SITE = "ft_sensor"
FT_FORCE = "ft_force"
FT_TORQUE = "ft_torque"
TCP_SITE = "tcp"
FLANGE_SITE = "flange"
PROBE_BODY = "probe"
FAULT_OBSTACLE = "fault_obstacle"
PLATE_THICKNESS = 0.01  # [m]
# Sliding, torsional, rolling friction of probe-scene contacts: a polished steel
# ball on a steel or granite plate (MuJoCo's default sliding friction is 1).
FRICTION = "0.2 0.005 0.0001"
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
# bearing [N m/rad] (harmonic drives of this size) and heavy damping that keeps
# the 1 ms explicit spring stable.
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
    compliance : bool
        A spring hinge after each motor hinge, invisible to the encoder.
    obstacles : tuple of Obstacle
    table_height : float
        Height of the table top below the base [m] (the base stands on it).
    """

    timestep: float = 0.001
    contact_solref: tuple[float, float] = (0.002, 1.0)
    link_errors: tuple[float, ...] | None = None
    compliance: bool = False
    obstacles: tuple[Obstacle, ...] = field(default=())
    table_height: float = 0.0


def _fmt(values: np.ndarray | tuple[float, ...] | list[float]) -> str:
    """Format numbers with full precision (repr), so placements survive the XML."""
    return " ".join(repr(float(v)) for v in np.ravel(values))


def _quat(rotation: np.ndarray) -> np.ndarray:
    """Return the unit quaternion (w, x, y, z) of a rotation matrix, shape (3, 3)."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).ravel())
    return quat


def true_placements(model: RobotModel, link_errors: tuple[float, ...] | None) -> np.ndarray:
    """Return the physical arm's placements, shape (7, 4, 4): 6 joints then the flange.

    ``link_errors`` [m], shape (6,): link i (from joint i to joint i+1, the
    flange for the last) grows by that length along its own direction.
    """
    placements = np.concatenate([model.joint_in_parent, model.flange_in_last[None]], axis=0)
    placements = placements.copy()
    if link_errors is None:
        return placements
    errors = np.asarray(link_errors, dtype=float)
    if errors.shape != (N_JOINTS,):
        raise ValueError(f"link_errors must have shape (6,), got {errors.shape}")
    for i in range(N_JOINTS):
        offset = placements[i + 1][:3, 3]
        length = float(np.linalg.norm(offset))
        if length > 1e-9:
            placements[i + 1][:3, 3] = offset * (1.0 + errors[i] / length)
    return placements


def robot_xml(model: RobotModel, probe: Probe, options: SceneOptions) -> str:
    """Return the MJCF document of the arm with its probe, sensors and servos."""
    placements = true_placements(model, options.link_errors)
    solref = _fmt(options.contact_solref)
    lines = [f'<mujoco model="{model.name}">', "  <worldbody>"]
    lines.append('    <body name="base" pos="0 0 0">')
    lines.append(
        '      <geom name="base_geom" type="cylinder" size="0.075 0.04" pos="0 0 0.04" '
        'mass="4.0" contype="0" conaffinity="0" rgba="0.3 0.3 0.35 1"/>'
    )
    indent = "      "
    for i in range(N_JOINTS):
        pos, quat = placements[i][:3, 3], _quat(placements[i][:3, :3])
        name = model.joint_names[i]
        lines.append(
            f'{indent}<body name="link{i + 1}" pos="{_fmt(pos)}" quat="{_fmt(quat)}" gravcomp="1">'
        )
        inner = indent + "  "
        axis = _fmt(model.joint_axes[i])
        lines.append(
            f'{inner}<joint name="{name}" type="hinge" axis="{axis}" limited="true" '
            f'range="{_fmt([model.lower[i], model.upper[i]])}" armature="{ARMATURE[i]!r}"/>'
        )
        if options.compliance:
            lines.append(
                f'{inner}<joint name="{name}{COMPLIANCE_SUFFIX}" type="hinge" axis="{axis}" '
                f'stiffness="{COMPLIANCE_STIFFNESS[i]!r}" damping="{COMPLIANCE_DAMPING[i]!r}"/>'
            )
        tip = placements[i + 1][:3, 3]
        lines.append(_link_geom(f"link{i + 1}_geom", tip, LINK_RADII[i], LINK_MASSES[i], inner))
        indent = inner
    flange = placements[N_JOINTS]
    lines.append(
        f'{indent}<site name="{FLANGE_SITE}" pos="{_fmt(flange[:3, 3])}" '
        f'quat="{_fmt(_quat(flange[:3, :3]))}" size="0.005"/>'
    )
    lines.extend(_probe_lines(probe, flange, solref, indent))
    for _ in range(N_JOINTS):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines.append("    </body>")
    lines.append("  </worldbody>")
    lines.append("  <actuator>")
    for i, name in enumerate(model.joint_names):
        lines.append(
            f'    <position name="{name}_servo" joint="{name}" kp="{SERVO_KP[i]!r}" '
            f'kv="{SERVO_KV[i]!r}" forcelimited="true" '
            f'forcerange="{-TORQUE_LIMITS[i]!r} {TORQUE_LIMITS[i]!r}"/>'
        )
    lines.append("  </actuator>")
    lines.append("  <sensor>")
    lines.append(f'    <force name="{FT_FORCE}" site="{FT_SITE}"/>')
    lines.append(f'    <torque name="{FT_TORQUE}" site="{FT_SITE}"/>')
    lines.append("  </sensor>")
    lines.append("</mujoco>")
    return "\n".join(lines) + "\n"


def _link_geom(name: str, tip: np.ndarray, radius: float, mass: float, indent: str) -> str:
    """Return a capsule from the body origin to ``tip`` (a sphere when they coincide)."""
    if np.linalg.norm(tip) < 1e-3:
        return (
            f'{indent}<geom name="{name}" type="sphere" size="{radius!r}" mass="{mass!r}" '
            'contype="0" conaffinity="0" rgba="0.6 0.65 0.7 1"/>'
        )
    return (
        f'{indent}<geom name="{name}" type="capsule" fromto="0 0 0 {_fmt(tip)}" '
        f'size="{radius!r}" mass="{mass!r}" contype="0" conaffinity="0" rgba="0.6 0.65 0.7 1"/>'
    )


def _probe_lines(probe: Probe, flange: np.ndarray, solref: str, indent: str) -> list[str]:
    """Return the probe body: shaft plus hemispherical tip, the FT site at the flange."""
    tcp = np.asarray(probe.tcp_in_flange, dtype=float)
    radius = float(probe.radius)
    shaft_radius = min(0.6 * radius, 0.006)
    inner = indent + "  "
    contact = f'contype="1" conaffinity="1" condim="3" friction="{FRICTION}" solref="{solref}"'
    return [
        f'{indent}<body name="{PROBE_BODY}" pos="{_fmt(flange[:3, 3])}" '
        f'quat="{_fmt(_quat(flange[:3, :3]))}" gravcomp="1">',
        f'{inner}<site name="{FT_SITE}" pos="0 0 0" size="0.01"/>',
        f'{inner}<geom name="probe_shaft" type="capsule" fromto="0 0 0 {_fmt(tcp)}" '
        f'size="{shaft_radius!r}" mass="0.10" {contact} rgba="0.8 0.8 0.8 1"/>',
        f'{inner}<geom name="probe_tip" type="sphere" pos="{_fmt(tcp)}" size="{radius!r}" '
        f'mass="0.05" {contact} rgba="0.9 0.2 0.2 1"/>',
        f'{inner}<site name="{TCP_SITE}" pos="{_fmt(tcp)}" size="0.002"/>',
        f"{indent}</body>",
    ]


def plate_geom(plate: Plate, index: int, solref: str) -> str:
    """Return a plate as a thin box whose top face is the plate surface."""
    u, v = plate.axes()
    rotation = np.column_stack([u, v, plate.normal])
    center = plate.point - plate.normal * (PLATE_THICKNESS / 2)
    half = (plate.size[0] / 2, plate.size[1] / 2, PLATE_THICKNESS / 2)
    return (
        f'    <geom name="plate_{index}" type="box" pos="{_fmt(center)}" '
        f'quat="{_fmt(_quat(rotation))}" size="{_fmt(half)}" contype="1" conaffinity="1" '
        f'condim="3" friction="{FRICTION}" solref="{solref}" rgba="0.2 0.5 0.8 1"/>'
    )


def plate_geom_name(index: int) -> str:
    """Return the MJCF geom name of plate ``index`` of the setup."""
    return f"plate_{index}"


def scene_xml(setup: CellSetup, options: SceneOptions) -> str:
    """Return the MJCF scene: table, plates, obstacles and a parked fault obstacle."""
    solref = _fmt(options.contact_solref)
    contact = f'contype="1" conaffinity="1" condim="3" friction="{FRICTION}" solref="{solref}"'
    top = -options.table_height
    lines = [
        '<mujoco model="zerocal_cell">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{options.timestep!r}" integrator="implicitfast" '
        'gravity="0 0 -9.81"/>',
        f'  <include file="{ROBOT_FILE}"/>',
        "  <worldbody>",
        f'    <geom name="table" type="box" pos="0 0 {top - 0.025!r}" size="1.0 1.0 0.025" '
        f'{contact} rgba="0.5 0.45 0.4 1"/>',
    ]
    lines.extend(plate_geom(p, i, solref) for i, p in enumerate(setup.plates))
    for obstacle in options.obstacles:
        lines.append(
            f'    <geom name="{obstacle.name}" type="box" pos="{_fmt(obstacle.center)}" '
            f'quat="{_fmt(obstacle.quat)}" size="{_fmt(obstacle.half_size)}" {contact} '
            'rgba="0.8 0.6 0.1 1"/>'
        )
    # A mocap box kept far away and non-colliding until a fault places it.
    lines.extend(
        [
            f'    <body name="{FAULT_OBSTACLE}" mocap="true" pos="0 0 -10">',
            f'      <geom name="{FAULT_OBSTACLE}" type="box" size="0.01 0.01 0.01" '
            f'contype="0" conaffinity="0" condim="3" solref="{solref}" rgba="0.9 0.1 0.9 1"/>',
            "    </body>",
            "  </worldbody>",
            "</mujoco>",
        ]
    )
    return "\n".join(lines) + "\n"


def build_model(setup: CellSetup, options: SceneOptions) -> mujoco.MjModel:
    """Return the compiled MuJoCo model of the cell (scene including the robot)."""
    assets = {ROBOT_FILE: robot_xml(setup.robot, setup.probe, options).encode()}
    return mujoco.MjModel.from_xml_string(scene_xml(setup, options), assets)
