"""Robots: one MJCF file read by Pinocchio (the controllers' model) and MuJoCo (the plant).

>>> import gproj_qp as g
>>> robot = g.load_robot("lwr4")
>>> robot.nv, robot.tau_max            # doctest: +SKIP
(7, array([176., 176., 100., 100., 100.,  38.,  38.]))

Units: joint positions [rad], velocities [rad/s], torques [N m], damping [N m s/rad].
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np
import pinocchio as pin

from .errors import ModelError, UnknownFrameError, UnknownRobotError
from .resources import robots_dir
from .validation import as_float, readonly

if TYPE_CHECKING:
    from .state import RobotState

__all__ = ["FrameInfo", "Robot", "available_robots", "load_robot"]

logger = logging.getLogger(__name__)

#: Name of the MJCF custom numeric that carries joint velocity limits [rad/s].
VELOCITY_LIMIT_NUMERIC = "v_max"
#: Name of the MJCF keyframe used as default posture q0.
HOME_KEYFRAME = "home"


@dataclass(frozen=True)
class FrameInfo:
    """A named frame of the Pinocchio model (site, body or joint frame)."""

    name: str
    id: int
    kind: str  # "site", "body" or "joint"
    parent_joint: str


def available_robots() -> tuple[str, ...]:
    """Names of the shipped robots (folders of ``robots/`` holding ``<name>.xml``)."""
    root = robots_dir()
    return tuple(sorted(p.name for p in root.iterdir() if (p / f"{p.name}.xml").is_file()))


def load_robot(name: str) -> Robot:
    """Load a shipped robot by name (``"lwr4"``) or an MJCF file by path."""
    path = Path(name)
    if path.suffix == ".xml" and path.is_file():
        return Robot.from_mjcf(path)
    names = available_robots()
    if name not in names:
        raise UnknownRobotError(name, names)
    return Robot.from_mjcf(robots_dir() / name / f"{name}.xml", name=name)


class Robot:
    """A fixed-base arm loaded from one MJCF file into Pinocchio and MuJoCo.

    Attributes (read-only numpy arrays, SI units):
        q_min, q_max: joint position limits [rad] (or [m] for slide joints).
        v_max: joint velocity limits [rad/s], from the MJCF custom numeric ``v_max``.
        tau_max: joint torque limits [N m], from ``actuatorfrcrange`` / motor ``ctrlrange``.
        damping: joint viscous damping D [N m s/rad] of the plant (MJCF joint damping).
        armature: reflected rotor inertia [kg m^2] (MJCF joint armature).
        q0: default posture [rad], the MJCF keyframe ``home`` (else ``qpos0``).
    """

    def __init__(self, mjcf_path: str | Path, *, name: str | None = None) -> None:
        path = Path(mjcf_path).resolve()
        if not path.is_file():
            raise ModelError(f"robot model file {path} does not exist")
        self.path = path
        self.name = name or path.stem
        try:
            self.mj_model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as exc:
            raise ModelError(f"MuJoCo cannot load {path}: {exc}") from exc
        try:
            self.model = pin.buildModelFromMJCF(str(path))
        except (RuntimeError, ValueError) as exc:  # pragma: no cover - depends on file
            raise ModelError(f"Pinocchio cannot load {path}: {exc}") from exc
        self._check_structure()
        self.model.gravity.linear = np.array(self.mj_model.opt.gravity, dtype=float)
        self.data = self.model.createData()
        self._read_limits()
        self._frames = self._collect_frames()
        #: (Pinocchio model, the compiled core's copy of it), made on first use
        self._core_model: tuple[Any, Any] | None = None

    @classmethod
    def from_mjcf(cls, path: str | Path, *, name: str | None = None) -> Robot:
        """Load any fixed-base MJCF arm with hinge/slide joints and one motor per joint."""
        return cls(path, name=name)

    # ------------------------------------------------------------------ structure
    def _check_structure(self) -> None:
        m = self.mj_model
        bad = [
            m.joint(j).name or str(j)
            for j in range(m.njnt)
            if int(m.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        ]
        if bad:
            raise ModelError(
                f"{self.path.name}: only hinge and slide joints are supported (fixed-base "
                f"arms); joints {bad} are free or ball joints"
            )
        if m.nq != m.nv or self.model.nq != m.nq or self.model.nv != m.nv:
            raise ModelError(
                f"{self.path.name}: Pinocchio (nq={self.model.nq}, nv={self.model.nv}) and "
                f"MuJoCo (nq={m.nq}, nv={m.nv}) disagree on the model size"
            )
        mj_names = [m.joint(j).name for j in range(m.njnt)]
        pin_names = list(self.model.names)[1:]
        if mj_names != pin_names:
            raise ModelError(
                f"{self.path.name}: joint order differs between MuJoCo {mj_names} and "
                f"Pinocchio {pin_names}; name every joint"
            )
        # Pinocchio ignores the pose of a jointless root body: insist on the identity.
        for b in range(1, m.nbody):
            if (
                m.body_parentid[b] == 0
                and m.body_jntnum[b] == 0
                and not (np.allclose(m.body_pos[b], 0.0) and np.allclose(m.body_quat[b], [1, 0, 0, 0]))
            ):
                raise ModelError(
                    f"{self.path.name}: root body {m.body(b).name!r} must be at the identity "
                    "pose (Pinocchio ignores it); mount the robot on its first jointed body"
                )
        if m.nu != m.nv:
            raise ModelError(f"{self.path.name}: expected one torque motor per joint ({m.nv}), found {m.nu}")
        for a in range(m.nu):
            if int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT) or m.actuator_trnid[a, 0] != a:
                raise ModelError(
                    f"{self.path.name}: actuator {a} ({m.actuator(a).name!r}) must drive joint "
                    f"{a} directly; order the motors like the joints"
                )
            if int(m.actuator_biastype[a]) != int(mujoco.mjtBias.mjBIAS_NONE) or (
                int(m.actuator_gaintype[a]) != int(mujoco.mjtGain.mjGAIN_FIXED)
            ):
                raise ModelError(
                    f"{self.path.name}: actuator {m.actuator(a).name!r} must be a plain torque motor (<motor>)"
                )

    def _read_limits(self) -> None:
        m = self.mj_model
        nv = m.nv
        q_min = np.full(nv, -np.inf)
        q_max = np.full(nv, np.inf)
        for j in range(m.njnt):
            if m.jnt_limited[j]:
                q_min[j], q_max[j] = m.jnt_range[j]
        tau_max = np.full(nv, np.inf)
        for j in range(m.njnt):
            if m.jnt_actfrclimited[j]:
                tau_max[j] = min(tau_max[j], float(np.max(np.abs(m.jnt_actfrcrange[j]))))
        for a in range(m.nu):
            if m.actuator_ctrllimited[a]:
                gear = abs(float(m.actuator_gear[a, 0]))
                tau_max[a] = min(tau_max[a], float(np.max(np.abs(m.actuator_ctrlrange[a]))) * gear)
        if not np.all(np.isfinite(tau_max)):
            missing = [m.joint(j).name for j in np.flatnonzero(~np.isfinite(tau_max))]
            raise ModelError(
                f"{self.path.name}: joints {missing} have no torque limit; set actuatorfrcrange "
                "on the joint and ctrlrange on its motor"
            )
        v_max = np.full(nv, np.inf)
        try:
            numeric = m.numeric(VELOCITY_LIMIT_NUMERIC)
        except KeyError:
            logger.warning(
                "%s has no custom numeric %r: joint velocity limits are unbounded",
                self.path.name,
                VELOCITY_LIMIT_NUMERIC,
            )
        else:
            data = np.array(numeric.data, dtype=float)
            if data.shape != (nv,) or np.any(data <= 0):
                raise ModelError(
                    f"{self.path.name}: custom numeric {VELOCITY_LIMIT_NUMERIC!r} must hold "
                    f"{nv} positive velocity limits [rad/s], got {data.tolist()}"
                )
            v_max = data
        try:
            q0 = np.array(m.keyframe(HOME_KEYFRAME).qpos, dtype=float)
        except KeyError:
            q0 = np.array(m.qpos0, dtype=float)
        self.q_min = readonly(q_min)
        self.q_max = readonly(q_max)
        self.v_max = readonly(v_max)
        self.tau_max = readonly(tau_max)
        self.damping = readonly(np.array(m.dof_damping, dtype=float))
        self.armature = readonly(np.array(m.dof_armature, dtype=float))
        self.q0 = readonly(q0)
        if not np.allclose(self.model.armature, self.armature):
            raise ModelError(f"{self.path.name}: Pinocchio and MuJoCo disagree on armature")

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

    # ------------------------------------------------------------------ accessors
    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    @property
    def dt(self) -> float:
        """The plant's integration step [s] (MJCF ``option timestep``)."""
        return float(self.mj_model.opt.timestep)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.model.names[1:])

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

    def scaled_torque_limits(self, scale: float) -> np.ndarray:
        """``tau_max * scale`` [N m], with ``scale`` in (0, 10]."""
        s = as_float(scale, "torque_limit_scale", low=0.0, high=10.0, low_open=True)
        return self.tau_max * s

    def describe(self) -> str:
        """A human-readable summary: joints, limits and frames."""
        lines = [f"robot {self.name!r} from {self.path}", f"  nq = {self.nq}, nv = {self.nv}"]
        lines.append(f"  plant timestep = {self.dt * 1e3:g} ms, gravity = {self.model.gravity.linear}")
        header = (
            f"  {'joint':<6} {'q_min [rad]':>12} {'q_max [rad]':>12} {'v_max [rad/s]':>14} "
            f"{'tau_max [N m]':>14} {'D [N m s/rad]':>14} {'q0 [rad]':>10}"
        )
        lines.append(header)
        for j, n in enumerate(self.joint_names):
            lines.append(
                f"  {n:<6} {self.q_min[j]:>12.4f} {self.q_max[j]:>12.4f} {self.v_max[j]:>14.4f} "
                f"{self.tau_max[j]:>14.1f} {self.damping[j]:>14.3f} {self.q0[j]:>10.4f}"
            )
        lines.append("  frames:")
        for f in self._frames.values():
            lines.append(f"    {f.name:<8} ({f.kind}, on joint {f.parent_joint})")
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"Robot(name={self.name!r}, nv={self.nv}, path={str(self.path)!r})"
