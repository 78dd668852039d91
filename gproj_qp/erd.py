"""Robots of ``example-robot-data`` by name: ``erd:<name>``.

With the package installed (``pip install example-robot-data``, a cmeel wheel of URDFs and
meshes; its COLLADA meshes need the ``meshes`` extra too), ``load_robot("erd:talos")``,
``gproj-qp check-robot erd:ur10`` and ``robot = "erd:go1"`` in a scenario load its URDFs
as they are: the names are its loaders' (``ur10``, ``panda``, ``talos``, ``go1``...), the home
posture is the SRDF's reference configuration where it has one (``standing``,
``half_sitting``, ``arm_up``...; the UR arms get an elbow-up posture of ours), the armature
its rotor parameters (``mass * gear_ratio^2``, the Talos), and legged robots get a floating
base whose height is found from their feet (:meth:`gproj_qp.robot.Robot.from_urdf`). Its
meshes are read where they lie (the package's own folder); nothing is copied or written.

:func:`erd_names` lists the robots of the installed version.
"""

from __future__ import annotations

import math
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import ModelError, UnknownRobotError

if TYPE_CHECKING:
    from .robot import Robot

__all__ = ["ERD_INSTALL", "ERD_PREFIX", "ErdRobot", "erd_names", "erd_robot", "erd_robots_dir", "load_erd_robot"]

#: the prefix of a robot name that names an example-robot-data robot
ERD_PREFIX = "erd:"
#: how to install it
ERD_INSTALL = "pip install 'gproj-qp[erd]' (example-robot-data and the COLLADA reader)"
_SHARE = Path("share") / "example-robot-data" / "robots"
#: an elbow-up posture away from the singularities, for the UR arms (their SRDFs have none)
_UR_HOME = (0.0, -1.2, 1.6, -1.97, -1.5708, 0.0)


@dataclass(frozen=True)
class ErdRobot:
    """One robot of example-robot-data: its files (inside ``robots/``) and how it stands."""

    urdf: str
    kind: str  # "arm", "hand", "mobile", "quadruped", "biped", "humanoid", "aerial"
    srdf: str | None = None
    posture: str | None = None  # the SRDF group_state used as home
    rotors: bool = False  # the SRDF's rotor parameters give the armature
    home: tuple[float, ...] | None = None  # ours, where the SRDF has no posture

    @property
    def floating(self) -> bool:
        return self.kind in ("quadruped", "biped", "humanoid", "aerial")


def _r(urdf: str, kind: str, srdf: str | None = None, posture: str | None = None, **kw: Any) -> ErdRobot:
    return ErdRobot(urdf, kind, srdf, posture, **kw)


#: the robots by name (the package's loaders' names), where each is in the package
ROBOTS: dict[str, ErdRobot] = {
    # arms and hands: a fixed base
    "ur3": _r("ur_description/urdf/ur3_robot.urdf", "arm", home=_UR_HOME),
    "ur3_limited": _r("ur_description/urdf/ur3_joint_limited_robot.urdf", "arm", home=_UR_HOME),
    "ur3_gripper": _r("ur_description/urdf/ur3_gripper.urdf", "arm", home=_UR_HOME),
    "ur5": _r("ur_description/urdf/ur5_robot.urdf", "arm", home=_UR_HOME),
    "ur5_limited": _r("ur_description/urdf/ur5_joint_limited_robot.urdf", "arm", home=_UR_HOME),
    "ur5_gripper": _r("ur_description/urdf/ur5_gripper.urdf", "arm", home=_UR_HOME),
    "ur10": _r("ur_description/urdf/ur10_robot.urdf", "arm", home=_UR_HOME),
    "ur10_limited": _r("ur_description/urdf/ur10_joint_limited_robot.urdf", "arm", home=_UR_HOME),
    "panda": _r("panda_description/urdf/panda.urdf", "arm", "panda_description/srdf/panda.srdf", "default"),
    "panda_collision": _r(
        "panda_description/urdf/panda_collision.urdf", "arm", "panda_description/srdf/panda.srdf", "default"
    ),
    "kinova": _r("kinova_description/robots/kinova.urdf", "arm", "kinova_description/srdf/kinova.srdf", "arm_up"),
    "z1": _r("z1_description/urdf/z1.urdf", "arm", "z1_description/srdf/z1.srdf", "arm_up"),
    "xarm7": _r("xarm_description/urdf/xarm7.urdf", "arm", "xarm_description/srdf/xarm7.srdf", "home"),
    "so100": _r("so_arm_description/urdf/so100.urdf", "arm"),
    "so101": _r("so_arm_description/urdf/so101.urdf", "arm"),
    "talos_arm": _r("talos_data/robots/talos_left_arm.urdf", "arm", "talos_data/srdf/talos.srdf", "half_sitting"),
    "baxter": _r(
        "baxter_description/urdf/baxter.urdf", "arm", "baxter_description/srdf/baxter_manipulation.srdf", "neutral"
    ),
    "finger_edu": _r(
        "finger_edu_description/robots/finger_edu.urdf", "arm", "finger_edu_description/srdf/finger_edu.srdf", "hanging"
    ),
    "asr_twodof": _r("asr_twodof_description/urdf/TwoDofs.urdf", "arm"),
    "allegro_right_hand": _r("allegro_hand_description/urdf/allegro_right_hand.urdf", "hand"),
    "allegro_left_hand": _r("allegro_hand_description/urdf/allegro_left_hand.urdf", "hand"),
    "tiago": _r("tiago_description/robots/tiago.urdf", "mobile"),
    "tiago_no_hand": _r("tiago_description/robots/tiago_no_hand.urdf", "mobile"),
    "tiago_pro": _r("tiago_pro_description/robots/tiago_pro.urdf", "mobile"),
    "pr2": _r("pr2_description/urdf/pr2.urdf", "mobile", "pr2_description/srdf/pr2.srdf", "tuck_left_arm"),
    # legged robots: a floating base
    "a1": _r("a1_description/urdf/a1.urdf", "quadruped", "a1_description/srdf/a1.srdf", "standing"),
    "b1": _r("b1_description/urdf/b1.urdf", "quadruped", "b1_description/srdf/b1.srdf", "standing"),
    "b1_z1": _r(
        "b1_description/urdf/b1-z1.urdf", "quadruped", "b1_description/srdf/b1-z1.srdf", "standing_with_arm_home"
    ),
    "go1": _r("go1_description/urdf/go1.urdf", "quadruped", "go1_description/srdf/go1.srdf", "standing"),
    "go2": _r("go2_description/urdf/go2.urdf", "quadruped", "go2_description/srdf/go2.srdf", "standing"),
    "anymal": _r(
        "anymal_b_simple_description/robots/anymal.urdf",
        "quadruped",
        "anymal_b_simple_description/srdf/anymal.srdf",
        "standing",
    ),
    "anymal_c": _r(
        "anymal_c_simple_description/urdf/anymal.urdf",
        "quadruped",
        "anymal_c_simple_description/srdf/anymal.srdf",
        "standing",
    ),
    "anymal_kinova": _r(
        "anymal_b_simple_description/robots/anymal-kinova.urdf",
        "quadruped",
        "anymal_b_simple_description/srdf/anymal-kinova.srdf",
        "standing_with_arm_up",
    ),
    "hyq": _r("hyq_description/robots/hyq_no_sensors.urdf", "quadruped", "hyq_description/srdf/hyq.srdf", "standing"),
    "laikago": _r("laikago_description/urdf/laikago.urdf", "quadruped"),
    "solo8": _r("solo_description/robots/solo.urdf", "quadruped", "solo_description/srdf/solo.srdf", "standing"),
    "solo12": _r("solo_description/robots/solo12.urdf", "quadruped", "solo_description/srdf/solo.srdf", "standing"),
    "quadruped": _r("quadruped_description/urdf/quadruped.urdf", "quadruped"),
    "bolt": _r("bolt_description/robots/bolt.urdf", "biped", "bolt_description/srdf/bolt.srdf", "standing"),
    "talos": _r(
        "talos_data/robots/talos_reduced.urdf", "humanoid", "talos_data/srdf/talos.srdf", "half_sitting", rotors=True
    ),
    "talos_box": _r(
        "talos_data/robots/talos_reduced_box.urdf",
        "humanoid",
        "talos_data/srdf/talos.srdf",
        "half_sitting",
        rotors=True,
    ),
    "talos_full": _r(
        "talos_data/robots/talos_full_v2.urdf", "humanoid", "talos_data/srdf/talos.srdf", "half_sitting", rotors=True
    ),
    "talos_full_box": _r(
        "talos_data/robots/talos_full_v2_box.urdf",
        "humanoid",
        "talos_data/srdf/talos.srdf",
        "half_sitting",
        rotors=True,
    ),
    "g1": _r("g1_description/urdf/g1_29dof_rev_1_0.urdf", "humanoid"),
    "g1_with_hands": _r("g1_description/urdf/g1_29dof_with_hand_rev_1_0.urdf", "humanoid"),
    "simple_humanoid": _r(
        "simple_humanoid_description/urdf/simple_humanoid.urdf",
        "humanoid",
        "simple_humanoid_description/srdf/simple_humanoid.srdf",
    ),
    "simple_humanoid_classical": _r(
        "simple_humanoid_description/urdf/simple_humanoid_classical.urdf",
        "humanoid",
        "simple_humanoid_description/srdf/simple_humanoid_classical.srdf",
    ),
    "romeo": _r("romeo_description/urdf/romeo.urdf", "humanoid"),
    "icub": _r("icub_description/robots/icub.urdf", "humanoid", "icub_description/srdf/icub.srdf", "half_sitting"),
    "icub_reduced": _r(
        "icub_description/robots/icub_reduced.urdf", "humanoid", "icub_description/srdf/icub.srdf", "half_sitting"
    ),
    "alexander": _r(
        "alexander_description/urdf/alexander_v1.lowerBodyOnly.urdf",
        "biped",
        "alexander_description/srdf/alexander.srdf",
        "default",
    ),
    "centauro": _r(
        "centauro_description/urdf/centauro.urdf",
        "quadruped",
        "centauro_description/srdf/centauro.srdf",
        "homing_nominal",
    ),
    "borinot": _r(
        "borinot_description/urdf/borinot_flying_arm_2.urdf",
        "aerial",
        "borinot_description/srdf/borinot_flying_arm_2.srdf",
        "home",
    ),
    "hextilt": _r(
        "hextilt_description/urdf/hextilt_flying_arm_5.urdf",
        "aerial",
        "hextilt_description/srdf/hextilt_flying_arm_5.srdf",
        "home",
    ),
}


def _candidates() -> list[Path]:
    """Where the package's ``robots/`` folder may be: the wheel's (cmeel) prefix inside the
    site-packages, then the prefixes of this Python and of ROS/conda environments."""
    out: list[Path] = []
    try:
        from importlib.metadata import PackageNotFoundError, distribution

        try:
            dist = distribution("example-robot-data")
            out.append(Path(str(dist.locate_file(Path("cmeel.prefix") / _SHARE))))
        except PackageNotFoundError:
            pass
    except ImportError:  # pragma: no cover - Python < 3.8
        pass
    for entry in sys.path:
        if entry:
            out.append(Path(entry) / "cmeel.prefix" / _SHARE)
    prefixes = [sys.prefix, *os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    prefixes += os.environ.get("CMAKE_PREFIX_PATH", "").split(os.pathsep)
    out += [Path(p) / _SHARE for p in prefixes if p]
    return out


def erd_robots_dir() -> Path:
    """The ``robots/`` folder of the installed example-robot-data; a :class:`ModelError`
    saying how to install it when it is not."""
    for cand in _candidates():
        if cand.is_dir():
            return cand
    raise ModelError(
        f"example-robot-data is not installed, so 'erd:<name>' robots cannot be loaded: {ERD_INSTALL} "
        "(and pip install 'gproj-qp[meshes]' for its COLLADA meshes), then gproj-qp list shows them"
    )


def erd_names(root: Path | None = None) -> tuple[str, ...]:
    """The robots of the installed example-robot-data (those whose URDF is there), sorted."""
    root = erd_robots_dir() if root is None else root
    return tuple(sorted(n for n, r in ROBOTS.items() if (root / r.urdf).is_file()))


def erd_robot(name: str) -> tuple[ErdRobot, Path]:
    """The entry of ``name`` (without the prefix) and the installed package's ``robots/``
    folder; an :class:`UnknownRobotError` listing the installed names."""
    root = erd_robots_dir()
    names = erd_names(root)
    if name not in names:
        raise UnknownRobotError(ERD_PREFIX + name, [ERD_PREFIX + n for n in names])
    return ROBOTS[name], root


def srdf_posture(srdf: Path, posture: str) -> dict[str, float]:
    """The joint values [rad] of an SRDF's ``group_state`` named ``posture`` (one-value
    joints; the root's pose is left to the feet)."""
    try:
        root = ET.parse(srdf).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ModelError(f"cannot read the SRDF {srdf}: {exc}") from exc
    states = [s for s in root.iter("group_state") if s.get("name") == posture]
    if not states:
        raise ModelError(f"{srdf.name} has no group_state {posture!r}")
    values: dict[str, float] = {}
    for s in states:
        for j in s.iter("joint"):
            parts = (j.get("value") or "").split()
            if len(parts) == 1 and j.get("name"):
                values[str(j.get("name"))] = float(parts[0])
    return values


def srdf_armature(srdf: Path) -> dict[str, float]:
    """The armature [kg m^2] of the SRDF's ``rotor_params``: ``mass * gear_ratio^2`` per
    joint (Pinocchio's rotor inertia and gear ratio; example-robot-data's convention)."""
    root = ET.parse(srdf).getroot()
    out: dict[str, float] = {}
    for params in root.iter("rotor_params"):
        for j in params.iter("joint"):
            name, mass, ratio = j.get("name"), j.get("mass"), j.get("gear_ratio")
            if name and mass is not None and ratio is not None:
                out[name] = float(mass) * float(ratio) ** 2
    return out


def load_erd_robot(name: str, *, package_dirs: Any = (), **options: Any) -> Robot:
    """The robot ``erd:<name>`` (``name`` with or without the prefix); ``options`` go to
    :meth:`~gproj_qp.robot.Robot.from_urdf` over the entry's (``q0``, ``floating_base``...)."""
    from .robot import Robot

    short = name[len(ERD_PREFIX) :] if name.startswith(ERD_PREFIX) else name
    entry, root = erd_robot(short)
    urdf = root / entry.urdf
    kw: dict[str, Any] = {"floating_base": entry.floating}
    notes: list[str] = []
    if entry.srdf and entry.posture and (root / entry.srdf).is_file():
        kw["q0"] = _known_joints(srdf_posture(root / entry.srdf, entry.posture), urdf)
        notes.append(f"home: the SRDF's {entry.posture!r} posture ({Path(entry.srdf).name})")
    elif entry.home is not None:
        kw["q0"] = list(entry.home)
        notes.append("home: an elbow-up posture of gproj_qp's (the SRDF has none)")
    if entry.rotors and entry.srdf and (root / entry.srdf).is_file():
        arm = _known_joints(srdf_armature(root / entry.srdf), urdf)
        if arm:
            kw["armature"] = arm
            notes.append(f"armature from the SRDF's rotor parameters ({Path(entry.srdf).name}: mass * gear_ratio^2)")
    kw.update(options)
    dirs = [package_dirs] if isinstance(package_dirs, (str, Path)) else list(package_dirs)
    robot = Robot.from_urdf(urdf, name=ERD_PREFIX + short, package_dirs=[*dirs, root.parent.parent], **kw)
    robot.notes[:0] = [f"example-robot-data's {short!r} ({entry.kind}): {entry.urdf}", *notes]
    return robot


def _known_joints(values: dict[str, float], urdf: Path) -> dict[str, float]:
    """``values`` restricted to the URDF's moving joints (an SRDF may name others), a
    revolute joint's value outside its limits brought into them by whole turns where that
    lands inside (the Kinova's SRDF has -pi/2 for a joint limited to [0.33, 5.95])."""
    root = ET.parse(urdf).getroot()
    joints = {j.get("name"): j for j in root if j.tag == "joint" and j.get("type") not in ("fixed", None)}
    out = {}
    for k, v in values.items():
        if k not in joints:
            continue
        limit = joints[k].find("limit")
        if joints[k].get("type") == "revolute" and limit is not None:
            lo, hi = float(limit.get("lower", "-inf")), float(limit.get("upper", "inf"))
            if not lo <= v <= hi:
                turned = v + 2.0 * math.pi * math.ceil((lo - v) / (2.0 * math.pi))
                v = turned if lo <= turned <= hi else v
        out[k] = v
    return out
