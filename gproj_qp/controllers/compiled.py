"""The compiled control cycle: model, tasks, projectors and command in one C call.

On the Python path a cycle makes some fifty Python-level calls (Pinocchio, every task,
the projector kernel, the command kernel, the result), and their overhead is most of
the time. Where the robot and the stack allow it, the controllers run the whole
cycle in ``gproj_qp/native/cycle.c`` instead:

* the model: forward kinematics, g(q) and (for the QP) M(q) and h(q, dq) of a serial
  chain of 1-DoF revolute or prismatic joints, from the Pinocchio model's joint
  placements, axes, inertias, armature and gravity (equal to Pinocchio to rounding,
  tested);
* the terms and PD laws (wrenches; desired accelerations and drifts for the dynamics
  formulation) of :class:`~gproj_qp.PostureTask`, :class:`~gproj_qp.PositionTask`,
  :class:`~gproj_qp.OrientationTask` and :class:`~gproj_qp.PoseTask` (exact classes: a
  subclass may change ``compute``);
* the stack's projectors, then the analytical torque, or the joint bounds and the QP
  formulation's unconstrained optimum, feasibility test and (if infeasible) its QP
  matrices, which the solver then solves.

Python keeps what may change between cycles: the priority matrix alpha(t), the targets
sampled at t, and the gains and targets a user may replace on a task (checked by
identity every cycle). Anything else -- user-defined task classes, branched or
multi-DoF joints, user constraints, matrix task weights, ``task_damping`` -- runs the
Python path; ``compiled_cycle`` on a controller says which one runs, and
``compiled_cycle_reason`` (or :func:`unsupported_reason`) why not. Both paths give the
same torques (tested to 1e-10 N m along closed-loop runs).

While the compiled cycle runs, ``controller.state`` (a :class:`~gproj_qp.RobotState`) is
not updated: read the model at a state through ``robot.state(q, dq)``.
"""

from __future__ import annotations

import ctypes
from typing import TYPE_CHECKING, Any

import numpy as np

from ..tasks.orientation_task import OrientationTask
from ..tasks.pose_task import PoseTask
from ..tasks.position_task import PositionTask
from ..tasks.posture_task import PostureTask
from ..trajectories import ConstantTarget

if TYPE_CHECKING:
    from ..robot import Robot
    from ..stack import TaskStack

__all__ = ["CompiledCycle", "CompiledModel", "model_unsupported_reason", "unsupported_reason"]

_REVOLUTE = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
_PRISMATIC = {"JointModelPX": (1.0, 0.0, 0.0), "JointModelPY": (0.0, 1.0, 0.0), "JointModelPZ": (0.0, 0.0, 1.0)}


def _joint_kind(jmodel: Any) -> tuple[int, np.ndarray] | None:
    """(0 revolute or 1 prismatic, unit axis in the joint frame), or None if neither."""
    name = jmodel.shortname()
    if name in _REVOLUTE:
        return 0, np.array(_REVOLUTE[name])
    if name in _PRISMATIC:
        return 1, np.array(_PRISMATIC[name])
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.array(jmodel.extract().axis, dtype=float)
        return (0 if name.startswith("JointModelRevolute") else 1), axis / np.linalg.norm(axis)
    return None


def model_unsupported_reason(model: Any) -> str | None:
    """Why the compiled model cannot represent a Pinocchio model (None: it can)."""
    if model.nq != model.nv or model.njoints != model.nv + 1:
        return "the model has joints with more than one degree of freedom (or nq != nv)"
    for k in range(1, model.njoints):
        if model.parents[k] != k - 1:
            return "the model is not a serial chain (a joint's parent is not the previous joint)"
        if _joint_kind(model.joints[k]) is None:
            return (
                f"joint {model.names[k]!r} is a {model.joints[k].shortname()}, not a 1-DoF revolute or prismatic joint"
            )
        if model.joints[k].idx_v != k - 1:
            return "the joints' velocity indices are not in chain order"
    return None


_COMPILED_TASKS = (PostureTask, PositionTask, OrientationTask, PoseTask)


def unsupported_reason(robot: Robot, stack: TaskStack) -> str | None:
    """Why a robot and stack cannot run the compiled cycle (None: they can)."""
    reason = model_unsupported_reason(robot.model)
    if reason:
        return reason
    if robot.nv > 64:
        return "more than 64 joints"
    for task in stack.tasks:
        if type(task) not in _COMPILED_TASKS:
            return (
                f"task {task.name!r} is a {type(task).__name__} "
                "(compiled: PostureTask, PositionTask, OrientationTask, PoseTask)"
            )
    return None


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


class CompiledModel:
    """The serial-chain model of ``cycle.c`` for a Pinocchio model (parameters and buffers).

    ``update(q, dq)`` fills ``g`` [N m] and, with ``dynamics=True``, ``M`` [kg m^2] and
    ``h`` = C dq + g [N m]; joint frames ``R``, ``o`` [m] and world axes ``z``.
    """

    def __init__(self, model: Any, lib: ctypes.CDLL, *, dynamics: bool, drift: bool = False) -> None:
        from .. import native

        reason = model_unsupported_reason(model)
        if reason:
            from ..errors import ModelError

            raise ModelError(f"the compiled model cannot represent {model.name!r}: {reason}")
        n = model.nv
        self.n = n
        jt, Rp, pp, ax, mass, lever, Ic = [], [], [], [], [], [], []
        for k in range(1, model.njoints):
            kind = _joint_kind(model.joints[k])
            if kind is None:  # pragma: no cover - excluded by model_unsupported_reason
                raise RuntimeError("unsupported joint")
            jt.append(kind[0])
            ax.append(kind[1])
            Mk = model.jointPlacements[k]
            Rp.append(np.array(Mk.rotation).ravel())
            pp.append(np.array(Mk.translation))
            In = model.inertias[k]
            mass.append(float(In.mass))
            lever.append(np.array(In.lever))
            Ic.append(np.array(In.inertia).ravel())
        f64 = np.float64
        self.buf: dict[str, np.ndarray] = {
            "jtype": np.array(jt, dtype=np.int32),
            "Rp": np.ascontiguousarray(Rp, dtype=f64),
            "pp": np.ascontiguousarray(pp, dtype=f64),
            "axis": np.ascontiguousarray(ax, dtype=f64),
            "mass": np.array(mass, dtype=f64),
            "lever": np.ascontiguousarray(lever, dtype=f64),
            "Icom": np.ascontiguousarray(Ic, dtype=f64),
            "armature": np.array(model.armature, dtype=f64),
            "gravity": np.array(model.gravity.linear, dtype=f64),
            "q": np.zeros(n),
            "dq": np.zeros(n),
            "R": np.zeros((n, 3, 3)),
            "o": np.zeros((n, 3)),
            "z": np.zeros((n, 3)),
            "S": np.zeros((n, 6)),
            "g": np.zeros(n),
            "M": np.zeros((n, n)),
            "h": np.zeros(n),
            "work": np.zeros(18 * n),
            "V": np.zeros((n, 6)),
            "Ab": np.zeros((n, 6)),
        }
        b = self.buf
        self.q, self.dq = b["q"], b["dq"]  #: the state the model was computed at [rad], [rad/s]
        self.R, self.o, self.z = b["R"], b["o"], b["z"]  #: joint frames (world) [-], [m]; joint axes
        self.g, self.M, self.h = b["g"], b["M"], b["h"]  #: g [N m], M [kg m^2], h [N m]
        self.args = native.ModelArgs(n=n, dynamics=int(dynamics), **{k: _ptr(v) for k, v in self.buf.items()})
        if not (dynamics and drift):  # the twists and drifts: for the dynamics formulation only
            self.args.V = self.args.Ab = None
        self._fn = lib.gproj_model
        self._addr = ctypes.addressof(self.args)

    def update(self, q: np.ndarray, dq: np.ndarray) -> None:
        """Recompute at ``q`` [rad], ``dq`` [rad/s] (trusted shapes)."""
        self.q[:] = q
        self.dq[:] = dq
        code = self._fn(self._addr)
        if code != 0:  # pragma: no cover - sizes fixed at construction
            raise RuntimeError(f"gproj_model failed with code {code}")


def pinocchio_frame(robot: Robot, frame_id: int) -> tuple[int, np.ndarray, np.ndarray]:
    """(parent joint as a chain index, -1 for the world; placement rotation, translation)."""
    fr = robot.model.frames[frame_id]
    parent = int(fr.parentJoint) - 1
    return parent, np.array(fr.placement.rotation), np.array(fr.placement.translation)


class CompiledCycle:
    """The whole cycle of one controller in one C call (see the module docstring).

    Built by :class:`~gproj_qp.controllers.base.Controller` when ``kernels`` allows it and
    :func:`unsupported_reason` returns None. ``mode`` is ``"analytical"``, ``"wrench"`` or
    ``"dynamics"``: the analytical mode writes the controller's torque buffer, the QP
    modes the buffers of its native wrench or dynamics kernel (``QPController._nw``,
    ``_nd``).
    """

    def __init__(self, ctrl: Any, mode: str, lib: ctypes.CDLL) -> None:
        from .. import native

        robot, stack = ctrl.robot, ctrl.stack
        self.mode = mode
        self.stack = stack
        self.tasks = stack.tasks
        n, m, nt = robot.nv, stack.dim, len(stack)
        self.model = CompiledModel(robot.model, lib, dynamics=(mode != "analytical"), drift=(mode == "dynamics"))
        mb = self.model.buf
        rows = ctrl._rows
        ttype: list[int] = []
        sel: list[int] = []
        fjoint: list[int] = []
        fR: list[np.ndarray] = []
        fp: list[np.ndarray] = []
        sel_ptr, tgt_ptr, gain_ptr = [0], [0], [0]
        for task in self.tasks:
            if isinstance(task, PostureTask):
                ttype.append(0)
                sel.extend(int(i) for i in task.indices)
                fjoint.append(-1)
                fR.append(np.eye(3).ravel())
                fp.append(np.zeros(3))
                tgt_ptr.append(tgt_ptr[-1] + 3 * task.dim)
            else:  # frame tasks: rows of [position; orientation]
                if isinstance(task, PositionTask):
                    ttype.append(1)
                    sel.extend(int(i) for i in task.rows)
                else:
                    ttype.append(2)
                    sel.extend([3, 4, 5] if isinstance(task, OrientationTask) else range(6))
                parent, R, p = pinocchio_frame(robot, task.frame_id)
                fjoint.append(parent)
                fR.append(R.ravel())
                fp.append(p)
                tgt_ptr.append(tgt_ptr[-1] + 18)  # p_d, v_d, a_d, R_d
            sel_ptr.append(len(sel))
            gain_ptr.append(gain_ptr[-1] + task.dim * task.dim)
        i32 = np.int32
        self.buf: dict[str, np.ndarray] = {
            "ttype": np.array(ttype, dtype=i32),
            "row0": np.array([r.start for r in rows] + [m], dtype=i32),
            "sel_ptr": np.array(sel_ptr, dtype=i32),
            "sel": np.array(sel or [0], dtype=i32),
            "fjoint": np.array(fjoint, dtype=i32),
            "fR": np.ascontiguousarray(fR, dtype=float),
            "fp": np.ascontiguousarray(fp, dtype=float),
            "tgt_ptr": np.array(tgt_ptr, dtype=i32),
            "target": np.zeros(tgt_ptr[-1]),
            "gain_ptr": np.array(gain_ptr, dtype=i32),
            "kp": np.zeros(gain_ptr[-1]),
            "kd": np.zeros(gain_ptr[-1]),
            "kpa": np.zeros(gain_ptr[-1]),
            "kda": np.zeros(gain_ptr[-1]),
            "ff": np.zeros(m),
            "A": np.zeros(m),
            "E": np.zeros(m),
            "dE": np.zeros(m),
        }
        b = self.buf
        self.E, self.dE = b["E"], b["dE"]
        # the stacked Jacobian and the wrenches are the controller's own buffers, so that
        # its projector and command kernels (bound to them) read what the tasks wrote
        self.J = ctrl._J
        self.accel = mode == "dynamics"
        self.W = np.zeros(m)
        mb_g = self.model.g
        B = np.zeros(m)
        if mode == "analytical":
            self.W = ctrl._W
            mb_g = ctrl._g
        elif mode == "wrench":
            nw = ctrl._nw if ctrl._nw is not None else ctrl._setup_native_wrench()
            self.W = nw["W"]
            mb_g = nw["g"]
        else:
            nw = ctrl._nd if ctrl._nd is not None else ctrl._setup_native_dynamics()
            B = nw["B"]
        self.A = b["A"]
        self._B = B  # kept alive: the task kernel holds its address
        # the model writes g where the command kernel reads it
        self.model.g = mb_g
        self.model.args.g = _ptr(mb_g)
        self.targets = [slice(tgt_ptr[i], tgt_ptr[i + 1]) for i in range(nt)]
        self.gains = [slice(gain_ptr[i], gain_ptr[i + 1]) for i in range(nt)]
        self._bound: list[tuple[Any, ...] | None] = [None] * nt
        self._has_target = [not isinstance(task, OrientationTask) for task in self.tasks]
        self._has_rotation = [isinstance(task, (OrientationTask, PoseTask)) for task in self.tasks]
        self.task_args = native.TaskArgs(
            ntask=nt,
            m=m,
            n=n,
            q=_ptr(mb["q"]),
            dq=_ptr(mb["dq"]),
            R=_ptr(mb["R"]),
            o=_ptr(mb["o"]),
            z=_ptr(mb["z"]),
            jtype=_ptr(mb["jtype"]),
            J=_ptr(self.J),
            W=_ptr(self.W),
            V=_ptr(mb["V"]),
            Ab=_ptr(mb["Ab"]),
            B=_ptr(B),
            accel=int(self.accel),
            **{k: _ptr(v) for k, v in b.items()},
        )
        proj = ctrl.projector
        proj._bind(self.J, ctrl._P)
        self._proj = proj
        self._proj_args = proj._args
        self.cycle_args = native.CycleArgs(
            model=ctypes.addressof(self.model.args),
            tasks=ctypes.addressof(self.task_args),
            proj=ctypes.addressof(proj._args),
        )
        if mode == "analytical":
            self.cycle_args.ana = ctrl._args_addr
        else:
            if mode == "wrench":
                self.cycle_args.wrench = ctrl._nw_addr
            else:
                self.cycle_args.dynamics = ctrl._nd_addr
            self._dtD = np.ascontiguousarray(ctrl._dt_D if ctrl.implicit_damping else np.zeros((n, n)))
            self._damping = np.ascontiguousarray(ctrl.damping, dtype=float)
            self.cycle_args.dtD = _ptr(self._dtD)
            self.cycle_args.damping = _ptr(self._damping)
            jb = ctrl.joint_bounds
            if jb is not None:
                # the bounds kernel's arguments, reading the model's q, dq and writing the
                # wrench kernel's lo, hi
                if not jb.native:  # pragma: no cover - the kernels are loaded here
                    raise RuntimeError("joint bounds without the native kernel")
                self._bounds_args = native.BoundsArgs.from_buffer_copy(jb._nb_args)
                self._bounds_args.q = _ptr(mb["q"])
                self._bounds_args.dq = _ptr(mb["dq"])
                self._bounds_args.lo = _ptr(nw["lo"])
                self._bounds_args.hi = _ptr(nw["hi"])
                self.cycle_args.bounds = ctypes.addressof(self._bounds_args)
        self._fn = lib.gproj_cycle
        self._addr = ctypes.addressof(self.cycle_args)
        self._alpha_id = 0

    def _bind_task(self, i: int, task: Any) -> tuple[Any, ...]:
        """Write a task's gains (dim x dim) and feed-forward into the kernel's buffers."""
        b = self.buf
        b["kp"][self.gains[i]] = task.kp.matrix.ravel()
        b["kd"][self.gains[i]] = task.kd.matrix.ravel()
        if self.accel:
            if task.accel_kp is None or task.accel_kd is None:
                task.acceleration(None)  # raises the GainError that names the task
            b["kpa"][self.gains[i]] = task.accel_kp.matrix.ravel()
            b["kda"][self.gains[i]] = task.accel_kd.matrix.ravel()
        sl = slice(self.buf["row0"][i], self.buf["row0"][i + 1])
        b["ff"][sl] = 0.0 if task.wrench_feedforward is None else task.wrench_feedforward
        target = task.target if self._has_target[i] else None
        rotation = task.target_rotation if self._has_rotation[i] else None
        key = (task.kp, task.kd, task.wrench_feedforward, target, task.accel_kp, task.accel_kd, rotation)
        tg = b["target"][self.targets[i]]
        if rotation is not None:
            tg[9:18] = np.asarray(rotation, dtype=float).ravel()
        if target is None:  # an orientation task: its rotation is fixed
            tg[:9] = 0.0
        elif isinstance(target, ConstantTarget):
            self._write_target(i, target, 0.0)
        self._bound[i] = key
        return key

    def _write_target(self, i: int, trajectory: Any, t: float) -> None:
        p, v, a = trajectory.sample(t)
        tg = self.buf["target"][self.targets[i]]
        k = p.shape[0]
        tg[:k] = p
        tg[k : 2 * k] = v
        tg[2 * k : 3 * k] = a

    def run(self, q: np.ndarray, dq: np.ndarray, t: float, alpha: np.ndarray) -> int:
        """One cycle at ``q`` [rad], ``dq`` [rad/s], ``t`` [s] with priority matrix ``alpha``:
        :meth:`prepare`, then :meth:`kernel` (the kernel's return code)."""
        self.prepare(q, dq, t, alpha)
        return self._fn(self._addr)

    def kernel(self) -> int:
        """The compiled part alone, on the inputs :meth:`prepare` wrote (for the benchmark)."""
        return self._fn(self._addr)

    def prepare(self, q: np.ndarray, dq: np.ndarray, t: float, alpha: np.ndarray) -> None:
        """The Python part: state, targets at ``t``, replaced gains or targets, alpha."""
        mq = self.model.q
        mq[:] = q
        self.model.dq[:] = dq
        bound, has_target, has_rotation = self._bound, self._has_target, self._has_rotation
        for i, task in enumerate(self.tasks):
            key = bound[i]
            target = task.target if has_target[i] else None
            if (
                key is None
                or key[0] is not task.kp
                or key[1] is not task.kd
                or key[2] is not task.wrench_feedforward
                or key[3] is not target
                or key[4] is not task.accel_kp
                or key[5] is not task.accel_kd
                or (has_rotation[i] and key[6] is not task.target_rotation)
            ):
                self._bind_task(i, task)
            if target is not None and type(target) is not ConstantTarget:
                self._write_target(i, target, t)
        proj = self._proj
        if id(alpha) != self._alpha_id:
            if not (alpha.flags.c_contiguous and alpha.dtype == np.float64):
                alpha = np.ascontiguousarray(alpha, dtype=float)
            self._alpha_ref = alpha  # keeps the array (and its address) alive
            self._alpha_id = id(alpha)
            self._proj_args.alpha = alpha.ctypes.data
            proj._alpha_ptr = (0, 0)  # the projector's own cache no longer describes its args
        proj._last_alpha = alpha
