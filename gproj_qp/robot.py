"""Robots: one Pinocchio model (the controllers') and one MuJoCo model (the plant), checked
to agree.

>>> import gproj_qp as g
>>> robot = g.load_robot("lwr4")
>>> robot.nv, robot.tau_max            # doctest: +SKIP
(7, array([176., 176., 100., 100., 100.,  38.,  38.]))

Where a robot comes from:

* :meth:`Robot.from_mjcf` -- one MJCF file read by both. Servo actuators (``<position>``,
  ``<velocity>``, ``<general>`` with a bias) are replaced by torque motors whose limit is
  the servo's ``forcerange`` or the joint's ``actuatorfrcrange`` (the controller commands
  torques); the conversion is listed in :attr:`Robot.notes`.
* :meth:`Robot.from_urdf` -- one URDF file: Pinocchio reads it, and the MuJoCo plant is
  generated from the same file (MuJoCo's URDF importer through ``mujoco.MjSpec``), with a
  torque motor per joint limited by the URDF ``effort``, the joint damping of the URDF's
  ``<dynamics>`` (or of the side file), and the plant step of the side file (1 ms default).
* :meth:`Robot.from_models` -- a ``pinocchio.Model`` and a ``mujoco.MjModel`` built by the
  user (motors only: convert servos with :meth:`from_mjcf`).

Model files are sized before any parser reads them (file size, links, joints, depth, with
the limits of :mod:`gproj_qp.model_size`): a huge model crashes Pinocchio's parser.

Every constructor compares the two models at random configurations inside the limits (the
mass matrix, gravity, and the positions and Jacobians of the frames both name) and refuses
them if they disagree (:attr:`Robot.agreement` holds the figures).

Velocity limits [rad/s] come from the MJCF custom numeric ``v_max``, the URDF ``velocity``,
or a side file; without any, a warning is logged once and they are unbounded
(:attr:`Robot.limit_sources` says where each limit came from).

Floating-base robots (humanoids, quadrupeds): ``floating_base = true`` in the side file
(or ``Robot.from_urdf(..., floating_base=True)``) roots the URDF on a free joint, in
Pinocchio (``JointModelFreeFlyer``) and in MuJoCo (a ``<freejoint>``), and keeps the
collision geometry in contact with the floor. The two conventions differ; the robot's
configuration ``q`` and velocity ``v`` always follow Pinocchio's (``q = [p (3), quaternion
x y z w (4), joints]``, ``v = [linear velocity in the base frame (3), angular velocity in
the base frame (3), joint velocities]``), and :meth:`Robot.model_state` /
:meth:`Robot.plant_state` convert from and to MuJoCo's (``qpos = [p, quaternion w x y z,
joints]``, ``qvel = [linear velocity in the world frame, angular velocity in the base
frame, joint velocities]``): ``qvel = T v`` with ``T = diag(R, I, I)``, so that
``M_pin = T^T M_mj T``, ``g_pin = T^T g_mj`` and ``J_pin = J_mj T`` (what
:meth:`Robot.check_agreement` compares, at random base poses). Joint arrays (``q_min``,
``tau_max``, ``damping``...) hold the actuated joints only; ``q0`` is the whole
configuration.

A side file ``<model stem>.toml`` next to the model file may give what the model files
cannot hold (all optional)::

    [robot]
    description = "Franka Emika Panda (example-robot-data, Apache-2.0)"
    home = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]   # [rad], the default q0
    timestep = 0.001                                         # [s] plant step (URDF)
    damping = [2.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0]            # [N m s/rad] plant joint damping
    armature = [0.0, ...]                                    # [kg m^2] (URDF)
    velocity_limits = [2.175, ...]                           # [rad/s] (overrides the model's)
    floating_base = true                                     # a free joint at the root (URDF)
    base_position = [0.0, 0.0, 0.772]                        # [m] the home base pose (floating)
    base_quaternion_wxyz = [1.0, 0.0, 0.0, 0.0]
    [robot.contact]                                          # the plant's contacts (floating)
    solref = [0.005, 1.0]                                    # MuJoCo's geom solref, solimp,
    solimp = [0.9, 0.95, 0.001, 0.5, 2.0]                    # friction; condim 3, elliptic
    friction = 1.0                                           # cones, impratio 10 by default

Units: joint positions [rad], velocities [rad/s], torques [N m], damping [N m s/rad].
"""

from __future__ import annotations

import copy
import logging
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ._lazy import mujoco
from .errors import GprojError, ModelError, UnknownFrameError, UnknownRobotError
from .model_size import ModelLimits, size_model_file
from .resources import robots_dir
from .urdf_import import load_meshes, prepare_urdf
from .validation import as_float, as_vector, readonly

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

if TYPE_CHECKING:
    from .state import RobotState

__all__ = ["ROBOT_FORMS", "FrameInfo", "ModelAgreement", "Robot", "available_robots", "load_robot"]

logger = logging.getLogger(__name__)

#: Name of the MJCF custom numeric that carries joint velocity limits [rad/s].
VELOCITY_LIMIT_NUMERIC = "v_max"
#: Name of the MJCF keyframe used as default posture q0.
HOME_KEYFRAME = "home"
_MODEL_SUFFIXES = (".xml", ".urdf")
_SIDE_KEYS = {
    "description", "home", "timestep", "damping", "armature", "velocity_limits", "model",
    "floating_base", "base_position", "base_quaternion_wxyz", "contact", "package_dirs",
}  # fmt: skip
_CONTACT_KEYS = {"solref", "solimp", "friction", "condim", "impratio"}
_WARNED: set[str] = set()


@dataclass(frozen=True)
class FrameInfo:
    """A named frame of the Pinocchio model (site, body or joint frame)."""

    name: str
    id: int
    kind: str  # "site", "body" or "joint"
    parent_joint: str


@dataclass(frozen=True)
class ModelAgreement:
    """How closely Pinocchio and MuJoCo agree at random configurations inside the limits."""

    configurations: int
    mass_matrix: float  #: largest |M_pin - M_mj| [kg m^2]
    gravity: float  #: largest |g_pin - g_mj| [N m]
    frame_position: float  #: largest frame position difference [m]
    frame_jacobian: float  #: largest linear frame Jacobian difference [m/rad]
    frames: tuple[str, ...]  #: the frames compared (named in both models)

    def describe(self) -> str:
        return (
            f"Pinocchio and MuJoCo agree at {self.configurations} random configurations: "
            f"|dM| <= {self.mass_matrix:.1e} kg m^2, |dg| <= {self.gravity:.1e} N m, frames "
            f"({len(self.frames)}) |dp| <= {self.frame_position:.1e} m, |dJ| <= {self.frame_jacobian:.1e}"
        )


def available_robots() -> tuple[str, ...]:
    """Names of the shipped robots (folders of ``robots/`` holding ``<name>.xml`` or ``<name>.urdf``)."""
    root = robots_dir()
    return tuple(sorted(p.name for p in root.iterdir() if any((p / f"{p.name}{s}").is_file() for s in _MODEL_SUFFIXES)))


#: what names a robot, for the messages of load_robot and the command line
ROBOT_FORMS = (
    "a robot here is a URDF file (.urdf), an MJCF file (.xml), a shipped robot's name (gproj-qp list), or "
    "erd:<name> for a robot of example-robot-data (erd:ur10, erd:talos; pip install 'gproj-qp[erd]')"
)
_MESH_SUFFIXES = (".stl", ".obj", ".dae", ".ply", ".msh", ".glb", ".gltf", ".off", ".3mf", ".fbx", ".3ds", ".blend")


def load_robot(name: str | Path, *, package_dirs: Any = ()) -> Robot:
    """Load a robot: a shipped one by name (``"lwr4"``), a model file by path (MJCF ``.xml``
    or ``.urdf``), or one of example-robot-data (``"erd:talos"``, :mod:`gproj_qp.erd`).
    ``package_dirs``: folders where a URDF's ``package://`` meshes are found (see
    :mod:`gproj_qp.urdf_import`)."""
    from .erd import ERD_PREFIX, load_erd_robot

    text = str(name)
    if text.startswith(ERD_PREFIX):
        return load_erd_robot(text, package_dirs=package_dirs)
    path = Path(text).expanduser()
    suffix = path.suffix.lower()
    if suffix in _MODEL_SUFFIXES:
        if not path.is_file():
            raise ModelError(f"robot model file {path} does not exist (a shipped robot is named without a suffix)")
        if suffix == ".urdf":
            return Robot.from_urdf(path, package_dirs=package_dirs)
        return Robot.from_mjcf(path)
    names = available_robots()
    if text in names:
        folder = robots_dir() / text
        if (folder / f"{text}.xml").is_file():  # the MJCF first (the LWR ships both)
            return Robot.from_mjcf(folder / f"{text}.xml", name=text)
        return Robot.from_urdf(folder / f"{text}.urdf", name=text, package_dirs=package_dirs)
    raise _not_a_robot(path, text, names)


def _not_a_robot(path: Path, text: str, names: tuple[str, ...]) -> GprojError:
    """The error for a name that is no robot: what it is instead, and what a robot is."""
    suffix = path.suffix.lower()
    if path.is_dir():
        found = sorted(
            str(p.relative_to(path))
            for pattern in ("*.urdf", "*.xml", "*/*.urdf", "*/*.xml")
            for p in path.glob(pattern)
        )
        hint = (
            f"; it holds {', '.join(found[:6])}{', ...' if len(found) > 6 else ''}: pass one of them" if found else ""
        )
        return ModelError(f"{path} is a folder, not a robot{hint}; {ROBOT_FORMS}")
    if suffix in _MESH_SUFFIXES:
        return ModelError(
            f"{path} is a mesh (a link's shape), not a robot: pass the URDF or MJCF file that uses it; {ROBOT_FORMS}"
        )
    if suffix == ".xacro":
        return ModelError(f"{path} is a xacro macro: expand it first (xacro {path.name} > robot.urdf); {ROBOT_FORMS}")
    if suffix == ".srdf":
        return ModelError(
            f"{path} is an SRDF (postures, groups), not a robot: pass the URDF it goes with; {ROBOT_FORMS}"
        )
    if suffix == ".toml":
        return ModelError(
            f"{path} is a TOML file (a robot's side file sits next to its model; a scenario goes to gproj-qp run): "
            f"{ROBOT_FORMS}"
        )
    if path.is_file() or suffix:
        return ModelError(f"{path} is not a robot model ({suffix or 'no suffix'}): {ROBOT_FORMS}")
    return UnknownRobotError(text, names, hint=ROBOT_FORMS)


def _side_file(model_path: Path) -> dict[str, Any]:
    """The ``[robot]`` table of the side file ``<stem>.toml`` next to a model file ({} if none)."""
    side = model_path.with_suffix(".toml")
    if not side.is_file():
        return {}
    try:
        data = tomllib.loads(side.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{side}: not valid TOML: {exc}") from exc
    table = data.get("robot", {})
    if not isinstance(table, dict):
        raise ModelError(f"{side}: [robot] must be a table")
    unknown = sorted(set(table) - _SIDE_KEYS)
    if unknown:
        raise ModelError(f"{side}: unknown key(s) {unknown} in [robot]; allowed are {sorted(_SIDE_KEYS)}")
    contact = table.get("contact", {})
    if not isinstance(contact, dict) or set(contact) - _CONTACT_KEYS:
        raise ModelError(f"{side}: [robot.contact] may hold {sorted(_CONTACT_KEYS)}, got {contact!r}")
    dirs = table.get("package_dirs", [])
    if isinstance(dirs, str):
        dirs = [dirs]
    if not isinstance(dirs, list) or not all(isinstance(d, str) and d for d in dirs):
        raise ModelError(
            f"{side}: package_dirs must be a list of folders (relative to the side file), got {table['package_dirs']!r}"
        )
    table["package_dirs"] = tuple((side.parent / Path(d).expanduser()).resolve() for d in dirs)
    table["_path"] = str(side)
    return table


def _is_motor(act: Any) -> bool:
    return (
        act.gaintype == mujoco.mjtGain.mjGAIN_FIXED
        and act.biastype == mujoco.mjtBias.mjBIAS_NONE
        and act.dyntype == mujoco.mjtDyn.mjDYN_NONE
    )


def _servo_kind(act: Any) -> str:
    if act.biastype == mujoco.mjtBias.mjBIAS_AFFINE and act.biasprm[1] != 0.0:
        return "position servo"
    if act.biastype == mujoco.mjtBias.mjBIAS_AFFINE and act.biasprm[2] != 0.0:
        return "velocity servo"
    return "general actuator"


def _motors_for_servos(spec: Any, source: str, notes: list[str]) -> list[str]:
    """Replace every joint servo of ``spec`` by a torque motor limited by its force range;
    where each replaced actuator's limit came from (``"its forcerange"``...)."""
    joints = {j.name: j for j in spec.joints}
    wheres: list[str] = []
    for act in spec.actuators:
        if act.trntype != mujoco.mjtTrn.mjTRN_JOINT:
            raise ModelError(
                f"{source}: actuator {act.name!r} does not drive a joint (transmission {act.trntype.name}); "
                "gproj_qp commands joint torques"
            )
        if _is_motor(act) and act.gear[0] == 1.0:
            continue
        joint = joints.get(act.target)
        if act.forcelimited != mujoco.mjtLimited.mjLIMITED_FALSE and act.forcerange[1] > act.forcerange[0]:
            lim, where = float(max(abs(act.forcerange[0]), abs(act.forcerange[1]))), "its forcerange"
        elif (
            joint is not None
            and joint.actfrclimited != mujoco.mjtLimited.mjLIMITED_FALSE
            and (joint.actfrcrange[1] > joint.actfrcrange[0])
        ):
            lim, where = (
                float(max(abs(joint.actfrcrange[0]), abs(joint.actfrcrange[1]))),
                "the joint's actuatorfrcrange",
            )
        elif _is_motor(act) and act.ctrllimited != mujoco.mjtLimited.mjLIMITED_FALSE:
            lim = float(max(abs(act.ctrlrange[0]), abs(act.ctrlrange[1])) * abs(act.gear[0]))
            where = "its ctrlrange times its gear"
        else:
            raise ModelError(
                f"{source}: actuator {act.name!r} ({_servo_kind(act)}) has no force limit to make a torque motor "
                "from: give it a forcerange, or its joint an actuatorfrcrange [N m]"
            )
        kind = "motor with gear" if _is_motor(act) else _servo_kind(act)
        act.set_to_motor()
        act.gear[0] = 1.0
        act.ctrlrange = [-lim, lim]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-lim, lim]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        notes.append(f"actuator {act.name!r} ({kind}) replaced by a torque motor limited to +-{lim:g} N m ({where})")
        wheres.append(where)
    return wheres


def _add_overview_camera(spec: Any, compiled: mujoco.MjModel, *, track: bool = False, qpos: Any = None) -> None:
    """A camera ``overview`` looking at the robot from the front left, above (images, videos),
    framed on its geometry at ``qpos`` (default: MuJoCo's reference posture); ``track``: it
    follows the centre of mass (a floating base)."""
    center = np.array(compiled.stat.center, dtype=float)
    extent = float(compiled.stat.extent)
    d = mujoco.MjData(compiled)
    if qpos is not None:
        d.qpos[:] = qpos
    mujoco.mj_forward(compiled, d)
    drawn = [g for g in range(compiled.ngeom) if compiled.geom_bodyid[g] != 0 and compiled.geom_rbound[g] > 0.0]
    if qpos is not None and drawn:
        r = compiled.geom_rbound[drawn][:, None]
        lo = np.min(d.geom_xpos[drawn] - r, axis=0)
        hi = np.max(d.geom_xpos[drawn] + r, axis=0)
        center = 0.5 * (lo + hi)
        extent = 0.9 * float(np.linalg.norm(hi - lo))  # the whole robot in a 45 degree view
    if track:  # MuJoCo keeps the camera's offset from the centre of mass at its reference posture
        d0 = mujoco.MjData(compiled)
        mujoco.mj_forward(compiled, d0)
        center = np.array(d0.subtree_com[0], dtype=float)
    pos = center + max(extent, 1.0) * np.array([0.85, -0.85, 0.4])
    forward = (center - pos) / np.linalg.norm(center - pos)
    x = np.cross(forward, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, forward)
    cam = spec.worldbody.add_camera(name="overview", pos=pos.tolist(), xyaxes=[*x.tolist(), *y.tolist()], fovy=45.0)
    if track:
        cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM


def _by_joint(value: Any, names: list[str], what: str, missing: float) -> Any:
    """A per-joint value given as ``{joint name: value}`` as a vector in ``names``' order
    (``missing`` where a joint is not named); anything else as it is."""
    if not isinstance(value, Mapping):
        return value
    unknown = sorted(set(value) - set(names))
    if unknown:
        raise ModelError(f"{what}: unknown joint(s) {unknown}; the joints are {names}")
    out = np.full(len(names), float(missing))
    for k, name in enumerate(names):
        if name in value:
            out[k] = float(as_float(value[name], f"{what}[{name!r}]"))
    return out


def _joint_ranges(m: mujoco.MjModel, floating: bool) -> tuple[np.ndarray, np.ndarray]:
    """The actuated joints' position ranges of a compiled model (+-inf where unlimited)."""
    first = 1 if floating else 0
    lo = np.array([m.jnt_range[j, 0] if m.jnt_limited[j] else -np.inf for j in range(first, m.njnt)])
    hi = np.array([m.jnt_range[j, 1] if m.jnt_limited[j] else np.inf for j in range(first, m.njnt)])
    return lo, hi


def _default_joints(q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """The default posture: 0 inside the ranges (a range's middle where 0 is at or past a limit)."""
    joints = np.clip(np.zeros(len(q_min)), q_min, q_max)
    mid = 0.5 * (np.where(np.isfinite(q_min), q_min, 0.0) + np.where(np.isfinite(q_max), q_max, 0.0))
    return np.where((joints <= q_min) | (joints >= q_max), mid, joints)


def _lowest_point(m: mujoco.MjModel, d: mujoco.MjData, g: int) -> float:
    """The lowest world z of geom ``g`` [m] (after a forward kinematics pass)."""
    R = d.geom_xmat[g].reshape(3, 3)
    c = d.geom_xpos[g]
    s = m.geom_size[g]
    kind = int(m.geom_type[g])
    G = mujoco.mjtGeom
    if kind == int(G.mjGEOM_SPHERE):
        return float(c[2] - s[0])
    if kind == int(G.mjGEOM_CAPSULE):
        return float(c[2] - abs(R[2, 2]) * s[1] - s[0])
    if kind == int(G.mjGEOM_CYLINDER):
        return float(c[2] - abs(R[2, 2]) * s[1] - s[0] * np.sqrt(max(0.0, 1.0 - R[2, 2] ** 2)))
    if kind == int(G.mjGEOM_ELLIPSOID):
        return float(c[2] - np.sqrt(np.sum((R[2] * s) ** 2)))
    if kind == int(G.mjGEOM_BOX):
        return float(c[2] - np.sum(np.abs(R[2]) * s))
    if kind == int(G.mjGEOM_MESH):
        mid = int(m.geom_dataid[g])
        verts = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        return float(np.min(verts @ R[2] + c[2]))
    aabb = m.geom_aabb[g]  # (centre, half sizes) in the geom frame: other kinds, bounded
    return float(c[2] + R[2] @ aabb[:3] - np.sum(np.abs(R[2]) * aabb[3:]))


def _floor_height(m: mujoco.MjModel, joints: Any, quat_wxyz: Any) -> tuple[float, str]:
    """The base height [m] at which the lowest collision geometry of a floating-base plant
    touches z = 0 at the posture ``joints`` (base orientation ``quat_wxyz``), and which geom that is."""
    d = mujoco.MjData(m)
    d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0] if quat_wxyz is None else quat_wxyz
    d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
    d.qpos[7:] = np.asarray(joints, dtype=float)
    mujoco.mj_kinematics(m, d)
    best, which = np.inf, -1
    for g in range(m.ngeom):
        if int(m.geom_bodyid[g]) == 0 or (m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0):
            continue
        z = _lowest_point(m, d, g)
        if z < best:
            best, which = z, g
    if which < 0:
        raise ModelError(
            "a floating-base robot without collision geometry cannot stand: give its feet <collision> elements, "
            "then the base starts where the lowest of them touches the floor"
        )
    body = m.body(int(m.geom_bodyid[which])).name
    name = m.geom(which).name
    return -best, (f"geom {name!r} of link {body!r}" if name else f"a geom of link {body!r}")


def _compile_hint(message: str) -> str:
    """What to do about a MuJoCo compile error of a generated plant ('' if nothing to add)."""
    if "mass and inertia of moving bodies" in message:
        return (
            " (MuJoCo needs mass and inertia on every link that moves, Pinocchio does not: give that link an "
            "<inertial>, or merge it into its child)"
        )
    if "mesh volume is too small" in message:
        return " (a visual or collision mesh that encloses no volume: remove it or give it thickness)"
    return ""


def _quat_matrix(wxyz: np.ndarray) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in wxyz)
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    return np.array(
        [
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ]
    )


#: the links' boxes' collision bits: with the floor (contype 1, conaffinity 2) only, never
#: with the feet (2, 1) or each other
_BODY_CONTYPE, _BODY_CONAFFINITY = 4, 1


def _add_body_boxes(spec: Any, m: Any, nj: int, home: Any, side: dict) -> int:
    """Give every link of a floating-base plant that has no collision geometry a box, the
    bounds of its visual meshes in its frame, colliding with the floor only (hidden, massless:
    the links' inertias are the URDF's), except where a box touches the floor at the home
    posture (standing: a foot's or an ankle's box would fight the feet's contact points).
    Returns how many boxes were kept."""
    colliding = {int(m.geom_bodyid[g]) for g in range(m.ngeom) if m.geom_contype[g] != 0 or m.geom_conaffinity[g] != 0}
    lo: dict[int, np.ndarray] = {}
    hi: dict[int, np.ndarray] = {}
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        if b == 0 or b in colliding or int(m.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_MESH):
            continue
        mid = int(m.geom_dataid[g])
        verts = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, m.geom_quat[g])
        pts = verts @ R.reshape(3, 3).T + m.geom_pos[g]
        lo[b] = np.minimum(lo.get(b, pts.min(axis=0)), pts.min(axis=0))
        hi[b] = np.maximum(hi.get(b, pts.max(axis=0)), pts.max(axis=0))
    if not lo:
        return 0
    bodies = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b): b for b in lo}
    added = []
    for body in spec.bodies:
        bid = bodies.get(body.name)
        if bid is None:
            continue
        half = np.maximum(0.5 * (hi[bid] - lo[bid]), 1e-3)
        geom = body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX, size=half.tolist(), pos=(0.5 * (hi[bid] + lo[bid])).tolist(),
            name=f"{body.name}_box", rgba=[0.5, 0.5, 0.5, 0.0], group=4,
        )  # fmt: skip
        geom.contype, geom.conaffinity = _BODY_CONTYPE, _BODY_CONAFFINITY
        geom.density = 0.0
        geom.mass = 0.0
        c = side.get("contact", {})
        geom.solref = list(c.get("solref", [0.005, 1.0]))
        geom.friction = [float(c.get("friction", 1.0)), 0.005, 0.0001]
        added.append(geom)
    # none may touch the floor at the home posture
    test = spec.compile()
    d = mujoco.MjData(test)
    if home is not None:
        home = np.asarray(home, dtype=float)
        d.qpos[7 : 7 + nj] = home[7:] if home.shape == (7 + nj,) else home[:nj]
    if side.get("base_position") is not None:
        d.qpos[:3] = side["base_position"]
    if side.get("base_quaternion_wxyz") is not None:
        d.qpos[3:7] = side["base_quaternion_wxyz"]
    mujoco.mj_forward(test, d)
    names = {gm.name for gm in added}
    touching = set()
    for i in range(d.ncon):
        for gid in (int(d.contact[i].geom1), int(d.contact[i].geom2)):
            nm = mujoco.mj_id2name(test, mujoco.mjtObj.mjOBJ_GEOM, gid)
            if nm in names:
                touching.add(nm)
    # a box within 1 cm of the floor standing would also catch on it: its lowest corner
    for gm in added:
        gid = mujoco.mj_name2id(test, mujoco.mjtObj.mjOBJ_GEOM, gm.name)
        R = d.geom_xmat[gid].reshape(3, 3)
        corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * test.geom_size[gid]
        if float((corners @ R.T + d.geom_xpos[gid])[:, 2].min()) < 0.01:
            touching.add(gm.name)
    for gm in added:
        if gm.name in touching:
            spec.delete(gm)
    return len(added) - len(touching)


class Robot:
    """A robot (fixed base, or floating base): the Pinocchio model of the controllers and the MuJoCo plant.

    Use :meth:`from_mjcf`, :meth:`from_urdf`, :meth:`from_models` or :func:`load_robot`.

    Attributes (read-only numpy arrays, SI units):
        q_min, q_max: joint position limits [rad] (or [m] for slide joints).
        v_max: joint velocity limits [rad/s].
        tau_max: joint torque limits [N m].
        damping: joint viscous damping D [N m s/rad] of the plant.
        armature: reflected rotor inertia [kg m^2].
        q0: default posture [rad] (MJCF keyframe ``home``, the side file's ``home``, or 0
            clipped into the joint ranges).
        notes: what was converted or is missing, in sentences.
        limit_sources: where each limit came from.
        agreement: the Pinocchio/MuJoCo comparison (:class:`ModelAgreement`).
    """

    def __init__(
        self,
        model: pin.Model,
        mj_model: mujoco.MjModel,
        *,
        name: str,
        path: Path | None = None,
        q0: Any = None,
        velocity_limits: Any = None,
        notes: tuple[str, ...] | list[str] = (),
        limit_sources: dict[str, str] | None = None,
        agreement_configurations: int = 12,
        base_pose: tuple[Any, Any] | None = None,
    ) -> None:
        self.path = path
        self.name = name
        self.model = model
        self.mj_model = mj_model
        self.notes: list[str] = list(notes)
        self.limit_sources: dict[str, str] = dict(limit_sources or {})
        #: a free joint at the root (a humanoid, a quadruped): q and v follow Pinocchio's conventions
        self.floating = self._check_structure()
        self.model.gravity.linear = np.array(self.mj_model.opt.gravity, dtype=float)
        self.data = self.model.createData()
        self._read_limits(q0, velocity_limits, base_pose)
        self._frames = self._collect_frames()
        #: (Pinocchio model, the compiled core's copy of it), made on first use
        self._core_model: tuple[Any, Any] | None = None
        self.agreement = self.check_agreement(agreement_configurations)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_file(cls, path: str | Path, *, name: str | None = None, **options: Any) -> Robot:
        """:meth:`from_mjcf` or :meth:`from_urdf` by the file's suffix."""
        path = Path(path)
        if path.suffix == ".urdf":
            return cls.from_urdf(path, name=name, **options)
        return cls.from_mjcf(path, name=name, **options)

    @classmethod
    def from_mjcf(
        cls,
        path: str | Path,
        *,
        name: str | None = None,
        velocity_limits: Any = None,
        q0: Any = None,
        limits: ModelLimits | Mapping[str, Any] | None = None,
    ) -> Robot:
        """A robot from one MJCF file (servo actuators become torque motors, see the module).
        The file is sized first (``limits``: see :mod:`gproj_qp.model_size`)."""
        path = Path(path).resolve()
        if not path.is_file():
            raise ModelError(f"robot model file {path} does not exist")
        size_model_file(path, limits)  # before a parser sees it: a huge model crashes Pinocchio's
        notes: list[str] = []
        try:
            spec = mujoco.MjSpec.from_file(str(path))
            replaced = _motors_for_servos(spec, path.name, notes)
            mj_model = spec.compile()
        except ValueError as exc:
            raise ModelError(f"MuJoCo cannot load {path}: {exc}") from exc
        try:
            model = pin.buildModelFromMJCF(str(path))
        except (RuntimeError, ValueError) as exc:  # pragma: no cover - depends on file
            raise ModelError(f"Pinocchio cannot load {path}: {exc}") from exc
        side = _side_file(path)
        sources = {"model": f"MJCF {path.name} (Pinocchio and MuJoCo)"}
        if replaced:  # the servos' limits, as the motors that replaced them keep them
            kept = len(spec.actuators) - len(replaced)
            said = {
                "its forcerange": "the actuators' forcerange",
                "the joint's actuatorfrcrange": "the joints' actuatorfrcrange",
                "its ctrlrange times its gear": "the motors' ctrlrange times gear",
            }
            sources["tau_max"] = (
                " / ".join(dict.fromkeys(said.get(w, w) for w in replaced))
                + f" ({len(replaced)} servos or geared motors made torque motors"
                + (f"; {kept} torque motors' ctrlrange)" if kept else ")")
            )
        if velocity_limits is None and "velocity_limits" in side:
            velocity_limits = side["velocity_limits"]
            sources["v_max"] = f"side file {Path(side['_path']).name}"
        if q0 is None and "home" in side:
            q0 = side["home"]
        return cls(
            model,
            mj_model,
            name=name or path.stem,
            path=path,
            q0=q0,
            velocity_limits=velocity_limits,
            notes=notes,
            limit_sources=sources,
        )

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        *,
        name: str | None = None,
        package_dirs: Any = (),
        timestep: float | None = None,
        damping: Any = None,
        armature: Any = None,
        velocity_limits: Any = None,
        q0: Any = None,
        floating_base: bool | None = None,
        limits: ModelLimits | Mapping[str, Any] | None = None,
    ) -> Robot:
        """A robot from one URDF file: Pinocchio reads it, and the MuJoCo plant is generated
        from the same file (MuJoCo's URDF importer) with a torque motor per joint limited by
        the URDF ``effort``, the joint damping of the URDF (or ``damping``), the plant step
        ``timestep`` [s] (default: the side file's, else 1 ms) and contacts off (a fixed-base
        arm touches nothing; the collision meshes are drawn). ``package_dirs``: folders where
        ``package://`` mesh paths are found (the URDF's folder is searched too).
        ``floating_base`` (default: the side file's, else False): root the robot on a free
        joint; then the plant keeps its collision geometry in contact with a floor (the
        side file's ``[robot.contact]`` parameters) and shows the URDF's visual meshes.
        The file is sized first (``limits``: see :mod:`gproj_qp.model_size`).
        """
        path = Path(path).resolve()
        if not path.is_file():
            raise ModelError(f"robot model file {path} does not exist")
        size_model_file(path, limits)  # before a parser sees it: a huge model crashes Pinocchio's
        side = _side_file(path)
        given = [package_dirs] if isinstance(package_dirs, (str, Path)) else list(package_dirs)
        dirs = tuple(Path(p).expanduser().resolve() for p in given) + tuple(side.get("package_dirs", ()))
        floating = bool(side.get("floating_base", False) if floating_base is None else floating_base)
        prepared = prepare_urdf(path, path.read_text(), package_dirs=dirs, floating=floating)
        try:
            pin_text = prepared.pinocchio_text
            model = (
                pin.buildModelFromXML(pin_text, pin.JointModelFreeFlyer())
                if floating
                else pin.buildModelFromXML(pin_text)
            )
        except (RuntimeError, ValueError) as exc:
            raise ModelError(f"Pinocchio cannot read {path}: {exc}") from exc
        notes: list[str] = list(prepared.notes)
        try:
            spec = mujoco.MjSpec.from_string(prepared.mujoco_text)
        except ValueError as exc:
            raise ModelError(f"MuJoCo cannot import {path}: {exc}") from exc
        load_meshes(spec, prepared, path.name, floating=floating, notes=notes)
        dt = as_float(
            timestep if timestep is not None else side.get("timestep", 1e-3), "timestep [s]", low=0.0, low_open=True
        )
        spec.option.timestep = dt
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        if floating:
            roots = list(spec.worldbody.bodies)
            if len(roots) != 1:
                raise ModelError(f"{path.name}: a floating-base robot needs one root link, found {len(roots)}")
            roots[0].add_freejoint(name="root_joint")
            notes.append(f"floating base: a free joint at the root link {roots[0].name!r}")
        hinge = [j for j in spec.joints if j.type in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)]
        nj = len(hinge)
        if damping is None and "damping" in side:
            damping = side["damping"]
        if damping is not None:
            D = as_vector(damping, nj, "damping [N m s/rad]", allow_scalar=True)
            for j, d in zip(hinge, D):
                j.damping[0] = float(d)  # (linear, higher-order terms)
            notes.append(f"plant joint damping {np.round(D, 4).tolist()} N m s/rad (from the side file or the caller)")
        if armature is None and "armature" in side:
            armature = side["armature"]
        if armature is not None:
            A = as_vector(_by_joint(armature, [j.name for j in hinge], "armature", 0.0), nj, "armature [kg m^2]",
                          allow_scalar=True)  # fmt: skip
            for j, a in zip(hinge, A):
                j.armature = float(a)
        if floating:  # the collision geometry touches the floor, nothing else (no self-collision)
            c = side.get("contact", {})
            spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
            spec.option.impratio = float(c.get("impratio", 10.0))
            for geom in spec.geoms:
                if geom.contype != 0 or geom.conaffinity != 0:
                    geom.contype, geom.conaffinity = 2, 1  # feet (2) collide with the floor (1) only
                    geom.condim = int(c.get("condim", 3))
                    geom.solref = list(c.get("solref", [0.005, 1.0]))
                    geom.solimp = list(c.get("solimp", [0.9, 0.95, 0.001, 0.5, 2.0]))
                    geom.friction = [float(c.get("friction", 1.0)), 0.005, 0.0001]
        else:
            # contacts off (a fixed-base arm touches nothing; self-collisions of the collision
            # meshes would stall the plant): the geoms stay, to be drawn
            spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        spec.visual.global_.offwidth = 1920
        spec.visual.global_.offheight = 1080
        for geom in spec.geoms:
            geom.rgba = (
                [0.85, 0.85, 0.88, 1.0]
                if geom.rgba[3] == 1.0 and tuple(geom.rgba[:3]) == (0.5, 0.5, 0.5)
                else geom.rgba
            )
        for j in hinge:
            if j.actfrclimited == mujoco.mjtLimited.mjLIMITED_FALSE or not j.actfrcrange[1] > 0.0:
                raise ModelError(f"{path.name}: joint {j.name!r} has no <limit effort>: its torque limit is unknown")
            lim = float(j.actfrcrange[1])
            act = spec.add_actuator()
            act.name = j.name
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.target = j.name
            act.set_to_motor()
            act.ctrlrange = [-lim, lim]
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        notes.append(
            f"MuJoCo plant generated from {path.name}: {nj} torque motors (limits = URDF efforts), step {dt:g} s"
        )
        try:
            alone = spec.compile()  # the robot alone: its joint ranges, its feet, the camera's frame
            friction = np.asarray(alone.dof_frictionloss[6 if floating else 0 :])
            if np.any(friction > 0.0):
                notes.append(
                    f"plant joint friction (URDF <dynamics friction>, MuJoCo frictionloss) up to {friction.max():g} "
                    "N m: no controller compensates it, so a task settles within about friction / stiffness of "
                    "its target"
                )
            if q0 is None and "home" in side:
                q0 = side["home"]
            if isinstance(q0, Mapping):  # {joint name: [rad]}, the others at 0 inside their ranges
                q0 = _by_joint(q0, [j.name for j in hinge], "home", np.nan)
                q0 = np.where(np.isnan(q0), _default_joints(*_joint_ranges(alone, floating)), q0)
            whole = q0 is not None and np.size(q0) == alone.nq and floating  # a whole configuration (Pinocchio's)
            home = _default_joints(*_joint_ranges(alone, floating)) if q0 is None else np.asarray(q0, dtype=float)
            if whole:
                home = home[7:]
            base_position = side.get("base_position")
            if floating and base_position is None and not whole:
                z, lowest = _floor_height(alone, home, side.get("base_quaternion_wxyz"))
                base_position = [0.0, 0.0, z]
                notes.append(
                    f"no base_position in the side file: the base starts at z = {z:.4f} m, where the lowest collision "
                    f"geometry at the home posture ({lowest}) touches the floor (z = 0)"
                )
            qpos = home if home.shape == (alone.nq,) else None
            if floating:
                quat = side.get("base_quaternion_wxyz") or [1.0, 0.0, 0.0, 0.0]
                q_all = np.asarray(q0, dtype=float) if whole else None
                qpos = (
                    np.concatenate([q_all[:3], q_all[[6, 3, 4, 5]], home])
                    if q_all is not None
                    else np.concatenate([base_position or [0.0, 0.0, 0.0], quat, home])
                )
            _add_overview_camera(spec, alone, track=floating, qpos=qpos)  # framed on the robot alone, at home
            spec.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1], diffuse=[0.7, 0.7, 0.7])
            floor = spec.worldbody.add_geom(
                type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.05], rgba=[0.3, 0.33, 0.38, 1], name="floor"
            )
            if not floating and qpos is not None:  # an arm hanging below its base: the floor under it
                d_home = mujoco.MjData(alone)
                d_home.qpos[:] = qpos
                mujoco.mj_kinematics(alone, d_home)
                low = min(
                    (_lowest_point(alone, d_home, g) for g in range(alone.ngeom) if alone.geom_bodyid[g] != 0),
                    default=0.0,
                )
                if low < 0.0:
                    floor.pos = [0.0, 0.0, low - 0.02]
                    notes.append(
                        f"the floor (images only: a fixed base has no contacts) drawn at z = {low - 0.02:.3f} m, "
                        "under the robot's lowest geometry at home"
                    )
            if floating:
                floor.contype, floor.conaffinity = 1, 2
                floor.condim = 3
                floor.solref = list(side.get("contact", {}).get("solref", [0.005, 1.0]))
                floor.solimp = list(side.get("contact", {}).get("solimp", [0.9, 0.95, 0.001, 0.5, 2.0]))
                floor.friction = [float(side.get("contact", {}).get("friction", 1.0)), 0.005, 0.0001]
            # (a fixed base: contacts are off in the options; a geom with contype 0 would be
            # discarded by discardvisual)
            mj_model = spec.compile()
            if floating:  # every other link collides with the floor too: a fall is a fall
                added = _add_body_boxes(spec, mj_model, nj, home, dict(side, base_position=base_position))
                if added:
                    mj_model = spec.compile()
                    notes.append(
                        f"{added} links without collision geometry got a box (their visual meshes' bounds) that "
                        "touches the floor only, so that a fall lands on the floor"
                    )
        except ValueError as exc:
            raise ModelError(f"MuJoCo cannot build the plant from {path}: {exc}{_compile_hint(str(exc))}") from exc
        sources = {
            "model": f"URDF {path.name} (Pinocchio; the MuJoCo plant generated from it)",
            "tau_max": "URDF effort",
        }
        if velocity_limits is None and "velocity_limits" in side:
            velocity_limits = side["velocity_limits"]
            sources["v_max"] = f"side file {Path(side['_path']).name}"
        elif velocity_limits is None:
            v = np.array(model.velocityLimit, dtype=float)[6 if floating else 0 :]  # the free flyer's are 1.8e308
            if v.shape == (nj,) and np.all(np.isfinite(v)) and np.all(v > 0.0) and np.all(v < 1e30):
                velocity_limits = v
                sources["v_max"] = "URDF velocity"
        base = (base_position, side.get("base_quaternion_wxyz")) if floating else None
        return cls(
            model, mj_model, name=name or path.stem, path=path, q0=q0, velocity_limits=velocity_limits, notes=notes,
            limit_sources=sources, base_pose=base,
        )  # fmt: skip

    @classmethod
    def from_models(
        cls,
        model: pin.Model,
        mj_model: mujoco.MjModel,
        *,
        name: str = "robot",
        velocity_limits: Any = None,
        q0: Any = None,
    ) -> Robot:
        """A robot from a Pinocchio model and a MuJoCo model built by the caller (one torque
        motor per joint; convert servos with :meth:`from_mjcf`). Both are copied."""
        if not isinstance(model, pin.Model):
            raise ModelError(f"model must be a pinocchio.Model, got {type(model).__name__}")
        if not isinstance(mj_model, mujoco.MjModel):
            raise ModelError(f"mj_model must be a mujoco.MjModel, got {type(mj_model).__name__}")
        return cls(
            pin.Model(model),
            copy.deepcopy(mj_model),
            name=name,
            q0=q0,
            velocity_limits=velocity_limits,
            limit_sources={"model": "a pinocchio.Model and a mujoco.MjModel given by the caller"},
        )

    # ------------------------------------------------------------------ structure
    def _where(self) -> str:
        return self.path.name if self.path is not None else self.name

    def _check_structure(self) -> bool:
        """Check the two models describe the same tree; True for a floating base."""
        m = self.mj_model
        src = self._where()
        free = int(mujoco.mjtJoint.mjJNT_FREE)
        floating = m.njnt > 0 and int(m.jnt_type[0]) == free and int(m.body_parentid[int(m.jnt_bodyid[0])]) == 0
        pin_free = self.model.njoints > 1 and self.model.joints[1].shortname() == "JointModelFreeFlyer"
        if floating != pin_free:
            raise ModelError(
                f"{src}: MuJoCo {'has' if floating else 'has no'} free joint at the root, Pinocchio "
                f"{'has' if pin_free else 'has no'} free-flyer root (build the Pinocchio model with "
                "pin.JointModelFreeFlyer() for a floating base)"
            )
        first = 1 if floating else 0
        bad = [
            m.joint(j).name or str(j)
            for j in range(first, m.njnt)
            if int(m.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        ]
        if bad:
            raise ModelError(
                f"{src}: only hinge and slide joints are supported below the root; "
                f"joints {bad} are free or ball joints (a floating base is one free joint at the root)"
            )
        off_q, off_v = (7, 6) if floating else (0, 0)
        if m.nq - off_q != m.nv - off_v or self.model.nq != m.nq or self.model.nv != m.nv:
            raise ModelError(
                f"{src}: Pinocchio (nq={self.model.nq}, nv={self.model.nv}) and "
                f"MuJoCo (nq={m.nq}, nv={m.nv}) disagree on the model size"
            )
        mj_names = [m.joint(j).name for j in range(first, m.njnt)]
        pin_names = list(self.model.names)[1 + first :]
        if mj_names != pin_names:
            raise ModelError(
                f"{src}: joint order differs between MuJoCo {mj_names} and Pinocchio {pin_names}; name every joint"
            )
        # Pinocchio ignores the pose of a jointless root body: insist on the identity.
        for b in range(1, m.nbody):
            if (
                m.body_parentid[b] == 0
                and m.body_jntnum[b] == 0
                and not (np.allclose(m.body_pos[b], 0.0) and np.allclose(m.body_quat[b], [1, 0, 0, 0]))
                and self.path is not None
                and self.path.suffix == ".xml"
            ):
                raise ModelError(
                    f"{src}: root body {m.body(b).name!r} must be at the identity "
                    "pose (Pinocchio ignores it); mount the robot on its first jointed body"
                )
        n = m.nv - off_v
        if n == 0 and not floating:
            raise ModelError(
                f"{src}: a fixed-base robot without moving joints: nothing for a torque controller to drive "
                "(a floating base is a free joint at the root: floating_base = true in the side file)"
            )
        if m.nu != n:
            raise ModelError(f"{src}: expected one torque motor per actuated joint ({n}), found {m.nu} actuators")
        for a in range(m.nu):
            if int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT) or m.actuator_trnid[a, 0] != a + first:
                raise ModelError(
                    f"{src}: actuator {a} ({m.actuator(a).name!r}) must drive joint {a + first} directly; "
                    "order the motors like the joints"
                )
            if int(m.actuator_biastype[a]) != int(mujoco.mjtBias.mjBIAS_NONE) or (
                int(m.actuator_gaintype[a]) != int(mujoco.mjtGain.mjGAIN_FIXED)
            ):
                raise ModelError(
                    f"{src}: actuator {m.actuator(a).name!r} must be a torque motor (Robot.from_mjcf converts servos)"
                )
        return floating

    def _read_limits(self, q0: Any, velocity_limits: Any, base_pose: tuple[Any, Any] | None = None) -> None:
        m = self.mj_model
        src = self._where()
        first = 1 if self.floating else 0
        off_v = 6 if self.floating else 0
        n = m.nv - off_v
        q_min = np.full(n, -np.inf)
        q_max = np.full(n, np.inf)
        for j in range(first, m.njnt):
            if m.jnt_limited[j]:
                q_min[j - first], q_max[j - first] = m.jnt_range[j]
        self.limit_sources.setdefault("q_min, q_max", "joint ranges of the model")
        tau_max = np.full(n, np.inf)
        for j in range(first, m.njnt):
            if m.jnt_actfrclimited[j]:
                tau_max[j - first] = min(tau_max[j - first], float(np.max(np.abs(m.jnt_actfrcrange[j]))))
        for a in range(m.nu):
            if m.actuator_ctrllimited[a]:
                gear = abs(float(m.actuator_gear[a, 0]))
                tau_max[a] = min(tau_max[a], float(np.max(np.abs(m.actuator_ctrlrange[a]))) * gear)
        if not np.all(np.isfinite(tau_max)):
            missing = [m.joint(j + first).name for j in np.flatnonzero(~np.isfinite(tau_max))]
            raise ModelError(
                f"{src}: joints {missing} have no torque limit; "
                "set actuatorfrcrange on the joint and ctrlrange on its motor"
            )
        self.limit_sources.setdefault("tau_max", "actuatorfrcrange of the joints / ctrlrange of the motors")
        if velocity_limits is not None:
            v_max = as_vector(velocity_limits, n, "velocity limits [rad/s]")
            if np.any(v_max <= 0.0):
                raise ModelError(f"{src}: velocity limits must be positive [rad/s], got {v_max.tolist()}")
            self.limit_sources.setdefault("v_max", "given by the caller")
        else:
            v_max = np.full(n, np.inf)
            try:
                numeric = m.numeric(VELOCITY_LIMIT_NUMERIC)
            except KeyError:
                key = str(self.path) if self.path is not None else f"models:{self.name}"
                if key not in _WARNED:
                    _WARNED.add(key)
                    logger.warning(
                        "%s gives no joint velocity limits (MJCF custom numeric %r, URDF velocity or a side file "
                        "velocity_limits): they are unbounded",
                        src,
                        VELOCITY_LIMIT_NUMERIC,
                    )
                self.notes.append("no joint velocity limits: unbounded (the QP's velocity bounds are inactive)")
                self.limit_sources["v_max"] = "none (unbounded)"
            else:
                data = np.array(numeric.data, dtype=float)
                if data.shape != (n,) or np.any(data <= 0):
                    raise ModelError(
                        f"{src}: custom numeric {VELOCITY_LIMIT_NUMERIC!r} must hold "
                        f"{n} positive velocity limits [rad/s], got {data.tolist()}"
                    )
                v_max = data
                self.limit_sources["v_max"] = f"MJCF custom numeric {VELOCITY_LIMIT_NUMERIC!r}"
        home = None
        if q0 is not None:
            q0 = np.asarray(q0, dtype=float)
            if self.floating and q0.shape == (m.nq,):
                home = q0  # a whole configuration, Pinocchio's convention
            else:
                home = as_vector(q0, n, "home posture q0 [rad]")
        else:
            try:
                key_q = np.array(m.keyframe(HOME_KEYFRAME).qpos, dtype=float)
                home = self.model_state(key_q, np.zeros(m.nv))[0] if self.floating else key_q
            except KeyError:
                home = _default_joints(q_min, q_max)
                self.notes.append(
                    "no home posture (MJCF keyframe 'home' or side file 'home'): q0 = 0 inside the ranges"
                )
        if self.floating and home.shape == (n,):
            pos = as_vector(
                base_pose[0] if base_pose and base_pose[0] is not None else [0, 0, 0], 3, "base_position [m]"
            )
            quat = as_vector(
                base_pose[1] if base_pose and base_pose[1] is not None else [1, 0, 0, 0], 4, "base_quaternion_wxyz"
            )
            if not 0.5 < np.linalg.norm(quat) < 2.0:
                raise ModelError(f"{src}: base_quaternion_wxyz must be a unit quaternion, got {quat.tolist()}")
            quat = quat / np.linalg.norm(quat)
            home = np.concatenate([pos, quat[[1, 2, 3, 0]], home])  # Pinocchio: x y z w
        self.q_min = readonly(q_min)
        self.q_max = readonly(q_max)
        self.v_max = readonly(v_max)
        self.tau_max = readonly(tau_max)
        self.damping = readonly(np.array(m.dof_damping[off_v:], dtype=float))
        self.armature = readonly(np.array(m.dof_armature[off_v:], dtype=float))
        self.q0 = readonly(np.array(home, dtype=float))
        if self.floating and np.any(np.array(m.dof_damping[:6]) != 0.0):
            raise ModelError(f"{src}: the free joint must have no damping")
        arm = np.array(self.model.armature, dtype=float)
        if not np.allclose(arm[off_v:], self.armature):
            if np.allclose(arm, 0.0):
                arm[off_v:] = self.armature  # a URDF carries none: the plant's
                self.model.armature = arm
            else:
                raise ModelError(f"{src}: Pinocchio and MuJoCo disagree on armature")

    # ------------------------------------------------------------------ floating-base conventions
    def model_state(self, qpos: Any, qvel: Any) -> tuple[np.ndarray, np.ndarray]:
        """(q, v) in Pinocchio's convention from MuJoCo's (qpos, qvel) (see the module).
        The identity for a fixed base."""
        qpos = np.asarray(qpos, dtype=float)
        qvel = np.asarray(qvel, dtype=float)
        if not self.floating:
            return qpos.copy(), qvel.copy()
        q = qpos.copy()
        q[3:7] = qpos[[4, 5, 6, 3]]  # w x y z -> x y z w
        v = qvel.copy()
        v[0:3] = _quat_matrix(qpos[3:7]).T @ qvel[0:3]  # world -> base frame
        return q, v

    def plant_state(self, q: Any, v: Any) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's (qpos, qvel) from Pinocchio's (q, v): the inverse of :meth:`model_state`."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if not self.floating:
            return q.copy(), v.copy()
        qpos = q.copy()
        qpos[3:7] = q[[6, 3, 4, 5]]  # x y z w -> w x y z
        qvel = v.copy()
        qvel[0:3] = _quat_matrix(qpos[3:7]) @ v[0:3]
        return qpos, qvel

    def _collect_frames(self) -> dict[str, FrameInfo]:
        frames: dict[str, FrameInfo] = {}
        kinds = {
            pin.FrameType.OP_FRAME: "site",
            pin.FrameType.BODY: "body",
            pin.FrameType.JOINT: "joint",
        }
        for fid, f in enumerate(self.model.frames):
            kind = kinds.get(f.type)
            if kind is None or f.name in frames:
                continue
            parent = self.model.names[int(f.parentJoint)]
            frames[f.name] = FrameInfo(f.name, fid, kind, parent)
        return frames

    def check_agreement(self, configurations: int = 12, *, seed: int = 0) -> ModelAgreement:
        """Compare Pinocchio and MuJoCo at random configurations inside the limits: the mass
        matrix, gravity, and the world positions and linear Jacobians of every body and site
        that both models name. Raises :class:`ModelError` where they disagree."""
        m = self.mj_model
        d = mujoco.MjData(m)
        pd = self.model.createData()
        rng = np.random.default_rng(seed)
        lo = np.where(np.isfinite(self.q_min), self.q_min, -np.pi)
        hi = np.where(np.isfinite(self.q_max), self.q_max, np.pi)
        pairs: list[tuple[str, int, int, str]] = []  # (name, pin frame, mj id, "body" | "site")
        for b in range(1, m.nbody):
            f = self._frames.get(m.body(b).name)
            if f is not None and f.kind == "body":
                pairs.append((f.name, f.id, b, "body"))
        for s in range(m.nsite):
            f = self._frames.get(m.site(s).name)
            if f is not None:
                pairs.append((f.name, f.id, s, "site"))
        errs = np.zeros(4)
        scale_M = scale_g = 1e-12
        Mmj = np.zeros((m.nv, m.nv))
        jacp = np.zeros((3, m.nv))
        n = len(self.q_min)
        for _ in range(int(configurations)):
            joints = lo + (hi - lo) * rng.random(n)
            if self.floating:  # a random base pose, converted to MuJoCo's conventions
                quat = rng.normal(size=4)
                quat /= np.linalg.norm(quat)  # x y z w
                q = np.concatenate([rng.uniform(-1.0, 1.0, 3), quat, joints])
            else:
                q = joints
            qpos, _ = self.plant_state(q, np.zeros(m.nv))
            d.qpos[:] = qpos
            d.qvel[:] = 0.0
            mujoco.mj_forward(m, d)
            mujoco.mj_fullM(m, d, Mmj)
            T = np.eye(m.nv)  # qvel = T v
            if self.floating:
                T[:3, :3] = _quat_matrix(qpos[3:7])
            M = pin.crba(self.model, pd, q)
            M = np.triu(M) + np.triu(M, 1).T
            g = pin.computeGeneralizedGravity(self.model, pd, q)
            errs[0] = max(errs[0], float(np.abs(M - T.T @ Mmj @ T).max()))
            errs[1] = max(errs[1], float(np.abs(g - T.T @ d.qfrc_bias).max()))
            scale_M = max(scale_M, float(np.abs(Mmj).max()))
            scale_g = max(scale_g, float(np.abs(d.qfrc_bias).max()))
            pin.computeJointJacobians(self.model, pd, q)
            pin.updateFramePlacements(self.model, pd)
            for _, fid, mid, kind in pairs:
                if kind == "body":
                    p_mj = d.xpos[mid]
                    mujoco.mj_jacBody(m, d, jacp, None, mid)
                else:
                    p_mj = d.site_xpos[mid]
                    mujoco.mj_jacSite(m, d, jacp, None, mid)
                errs[2] = max(errs[2], float(np.abs(pd.oMf[fid].translation - p_mj).max()))
                J = pin.getFrameJacobian(self.model, pd, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
                errs[3] = max(errs[3], float(np.abs(J - jacp @ T).max()))
        ag = ModelAgreement(
            int(configurations),
            float(errs[0]),
            float(errs[1]),
            float(errs[2]),
            float(errs[3]),
            tuple(p[0] for p in pairs),
        )
        src = self._where()
        if errs[0] > 1e-6 * scale_M or errs[1] > 1e-6 * (1.0 + scale_g) or errs[2] > 1e-7 or errs[3] > 1e-6:
            raise ModelError(f"{src}: Pinocchio and MuJoCo disagree: {ag.describe()} (tolerance 1e-6 relative)")
        return ag

    # ------------------------------------------------------------------ accessors
    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        """Velocity coordinates: the joints, and the base's 6 for a floating base."""
        return int(self.model.nv)

    @property
    def n_joints(self) -> int:
        """Actuated joints (the torque's size)."""
        return len(self.q_min)

    @property
    def joint_q_index(self) -> np.ndarray:
        """Where the actuated joints sit in ``q`` (after the base's 7 for a floating base)."""
        return np.arange(self.n_joints) + (7 if self.floating else 0)

    @property
    def joint_v_index(self) -> np.ndarray:
        """Where the actuated joints sit in ``v`` (after the base's 6 for a floating base)."""
        return np.arange(self.n_joints) + (6 if self.floating else 0)

    @property
    def mass(self) -> float:
        """Total mass [kg] (Pinocchio's model)."""
        return float(sum(inertia.mass for inertia in self.model.inertias))

    @property
    def dt(self) -> float:
        """The plant's integration step [s] (MJCF ``option timestep``)."""
        return float(self.mj_model.opt.timestep)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The actuated joints, in the order of ``tau`` (the base's free joint excluded)."""
        return tuple(self.model.names[2:] if self.floating else self.model.names[1:])

    @property
    def frame_names(self) -> tuple[str, ...]:
        return tuple(self._frames)

    @property
    def site_names(self) -> tuple[str, ...]:
        return tuple(n for n, f in self._frames.items() if f.kind == "site")

    def frame(self, name: str) -> FrameInfo:
        """Look up a frame by name; the error lists the valid names."""
        try:
            return self._frames[name]
        except KeyError:
            raise UnknownFrameError(name, self._frames) from None

    def frame_id(self, name: str) -> int:
        return self.frame(name).id

    def joint_index(self, name: str) -> int:
        """Index in q of the joint ``name``."""
        names = self.joint_names
        if name not in names:
            from .errors import UnknownNameError

            raise UnknownNameError(name, names, what="joint")
        return names.index(name)

    def state(self, q: np.ndarray | None = None, dq: np.ndarray | None = None) -> RobotState:
        """A new :class:`~gproj_qp.state.RobotState` at ``(q, dq)`` (default ``q0``, 0)."""
        from .state import RobotState

        s = RobotState(self)
        s.update(self.q0 if q is None else q, np.zeros(self.nv) if dq is None else dq)
        return s

    def plant_model(self) -> mujoco.MjModel:
        """A fresh copy of the MuJoCo plant (a simulation may change it: mismatch studies)."""
        return copy.deepcopy(self.mj_model)

    def scaled_torque_limits(self, scale: float) -> np.ndarray:
        """``tau_max * scale`` [N m], with ``scale`` in (0, 10]."""
        s = as_float(scale, "torque_limit_scale", low=0.0, high=10.0, low_open=True)
        return self.tau_max * s

    def floor_contacts(self, tolerance: float = 0.005) -> list[dict[str, Any]]:
        """Where the plant's collision geometry touches the floor at ``q0`` (a floating base),
        as ``[[contacts]]`` tables of a scenario: per link whose geometry comes within
        ``tolerance`` [m] of the lowest point, ``kind = "point"`` for a round foot (a sphere
        holding the link's origin, or a mesh whose patch within 1 mm of the floor is much
        narrower than within ``tolerance``, its origin above it: a quadruped's), else
        ``kind = "surface"`` with the corners of the touching points' rectangle in the
        floor's plane, in the link's frame [m]. Empty for a fixed base."""
        if not self.floating:
            return []
        m = self.mj_model
        d = mujoco.MjData(m)
        d.qpos[:], _ = self.plant_state(self.q0, np.zeros(self.nv))
        mujoco.mj_kinematics(m, d)
        touching: dict[int, list[np.ndarray]] = {}
        spheres: dict[int, tuple[np.ndarray, float]] = {}  # a sphere foot: its centre and radius
        low = np.inf
        geoms = [
            g
            for g in range(m.ngeom)
            if m.geom_bodyid[g] != 0 and (m.geom_contype[g] & 2 or m.geom_conaffinity[g] & 2)  # the feet's class
        ]
        for g in geoms:
            low = min(low, _lowest_point(m, d, g))
        G = mujoco.mjtGeom
        for g in geoms:
            if _lowest_point(m, d, g) > low + tolerance:
                continue
            b = int(m.geom_bodyid[g])
            R, c = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g]
            kind = int(m.geom_type[g])
            if kind == int(G.mjGEOM_SPHERE):
                pts = (c - [0.0, 0.0, m.geom_size[g, 0]])[None, :]
                spheres[b] = (c, float(m.geom_size[g, 0]))
            elif kind == int(G.mjGEOM_MESH):
                mid = int(m.geom_dataid[g])
                pts = m.mesh_vert[m.mesh_vertadr[mid] : m.mesh_vertadr[mid] + m.mesh_vertnum[mid]] @ R.T + c
            elif kind == int(G.mjGEOM_BOX):
                signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
                pts = (signs * m.geom_size[g]) @ R.T + c
            else:  # capsules, cylinders, ellipsoids: the lowest point
                pts = np.array([[c[0], c[1], _lowest_point(m, d, g)]])
            pts = pts[pts[:, 2] <= low + tolerance]
            touching.setdefault(b, []).extend(pts)
        out: list[dict[str, Any]] = []
        for b, pts_w in touching.items():
            name = m.body(b).name
            Rb, pb = d.xmat[b].reshape(3, 3), d.xpos[b]
            if b in spheres and len(pts_w) == 1 and np.linalg.norm(spheres[b][0] - pb) < spheres[b][1]:
                out.append({"name": name, "frame": name, "kind": "point"})
                continue
            P = (np.array(pts_w) - pb) @ Rb  # in the link's frame
            n = Rb.T @ np.array([0.0, 0.0, 1.0])  # the floor's normal in the link's frame
            axis = int(np.argmin(np.abs(n)))  # the link axis most parallel to the floor
            u = np.eye(3)[axis] - n * n[axis]
            u /= np.linalg.norm(u)
            v = np.cross(n, u)
            a, bb, h = P @ u, P @ v, float(np.mean(P @ n))
            heights = np.array(pts_w)[:, 2]
            flat = heights <= heights.min() + 1e-3  # the points within 1 mm of the lowest one
            lowest = np.array(pts_w)[int(np.argmin(heights))]
            if (
                np.ptp(heights) > 2e-3
                and np.ptp(a[flat]) < 0.7 * np.ptp(a)
                and np.ptp(bb[flat]) < 0.7 * np.ptp(bb)
                and np.linalg.norm((lowest - pb)[:2]) < 0.01
            ):  # a round foot under the link's origin: the patch within 1 mm of the floor is much
                # narrower than within 5 mm (a ball's by sqrt(5); a sole's the same): it has no sole
                out.append({"name": name, "frame": name, "kind": "point"})
                continue
            if np.ptp(a) < 1e-3 or np.ptp(bb) < 1e-3:
                continue  # a line or a point that is no frame's origin: no contact of either kind
            corners = [h * n + x * u + y * v for x in (a.min(), a.max()) for y in (bb.min(), bb.max())]
            out.append(
                {"name": name, "frame": name, "kind": "surface", "points": [np.round(c, 4).tolist() for c in corners]}
            )
        return sorted(out, key=lambda c: c["name"])

    def describe(self) -> str:
        """A human-readable summary: joints, limits and frames."""
        where = str(self.path) if self.path is not None else "(models given in code)"
        lines = [f"robot {self.name!r} from {where}", f"  nq = {self.nq}, nv = {self.nv}, mass {self.mass:.3f} kg"]
        if self.floating:
            lines.append(
                f"  floating base: home base position {np.round(self.q0[:3], 4).tolist()} m, quaternion (x y z w) "
                f"{np.round(self.q0[3:7], 4).tolist()}; {self.n_joints} actuated joints"
            )
        lines.append(f"  plant timestep = {self.dt * 1e3:g} ms, gravity = {self.model.gravity.linear}")
        w = max(14, *(len(n) for n in self.joint_names))
        header = (
            f"  {'joint':<{w}} {'q_min [rad]':>12} {'q_max [rad]':>12} {'v_max [rad/s]':>14} "
            f"{'tau_max [N m]':>14} {'D [N m s/rad]':>14} {'q0 [rad]':>10}"
        )
        lines.append(header)
        for j, n in enumerate(self.joint_names):
            lines.append(
                f"  {n:<{w}} {self.q_min[j]:>12.4f} {self.q_max[j]:>12.4f} {self.v_max[j]:>14.4f} "
                f"{self.tau_max[j]:>14.1f} {self.damping[j]:>14.3f} {self.q0[self.joint_q_index[j]]:>10.4f}"
            )
        lines.append("  limits from: " + "; ".join(f"{k}: {v}" for k, v in self.limit_sources.items()))
        lines.append(f"  {self.agreement.describe()}")
        for note in self.notes:
            lines.append(f"  note: {note}")
        lines.append("  frames:")
        for f in self._frames.values():
            lines.append(f"    {f.name:<20} ({f.kind}, on joint {f.parent_joint})")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Robot(name={self.name!r}, nv={self.nv}, path={str(self.path)!r})"
