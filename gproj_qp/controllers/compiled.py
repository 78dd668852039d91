"""The compiled control cycle: one call into the C++ core per cycle.

Where the robot, the stack and the backend allow it (see :func:`unsupported_reason`), a
controller runs its whole cycle in ``gproj_qp._core`` (``cpp/src/controller.cpp``):
Pinocchio's model terms (kinematics, frame Jacobians and drifts, M, h, g), the task terms
and PD laws of :class:`~gproj_qp.PostureTask`, :class:`~gproj_qp.PositionTask`,
:class:`~gproj_qp.OrientationTask` and :class:`~gproj_qp.PoseTask`, the stack's projectors,
and the command: the analytical torque, or the joint bounds and the QP of the ``wrench``
or ``dynamics`` formulation, assembled and solved with ProxQP's dense solver within the
cycle's time budget.

Python keeps what may change between cycles: the priority matrix alpha(t), the targets
sampled at t, and the gains and targets a user may replace on a task (noticed by identity
every cycle). The Python implementation of the same cycle (the controllers' ``_front_end``
and ``_command``) is the reference; tests hold both equal along closed-loop runs.

While the compiled cycle runs, ``controller.state`` (a :class:`~gproj_qp.RobotState`) is
not updated: read the model at a state through ``robot.state(q, dq)``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..tasks.base import CHANGES as _CHANGES
from ..tasks.com_task import CoMTask
from ..tasks.orientation_task import OrientationTask
from ..tasks.pose_task import PoseTask
from ..tasks.position_task import PositionTask
from ..tasks.posture_task import PostureTask
from ..trajectories import ConstantTarget

if TYPE_CHECKING:
    from ..robot import Robot
    from ..stack import TaskStack

__all__ = ["CoreCycle", "core_model", "unsupported_reason"]

_COMPILED_TASKS = (PostureTask, PositionTask, OrientationTask, PoseTask)
_TYPES: dict[type, int] = {PostureTask: 0, PositionTask: 1, OrientationTask: 2, PoseTask: 3, CoMTask: 4}


def unsupported_reason(robot: Robot, stack: TaskStack) -> str | None:
    """Why a robot and stack cannot run the compiled cycle (None: they can): a fixed base
    with joints whose configuration is their velocity, or a free-flyer root followed by
    1-DoF joints (the floating-base cycle, which also takes centre-of-mass tasks)."""
    model = robot.model
    tasks: tuple[type, ...] = _COMPILED_TASKS
    if getattr(robot, "floating", False):
        one_dof = all(model.joints[j].nq == 1 and model.joints[j].nv == 1 for j in range(2, model.njoints))
        if model.nq != model.nv + 1 or not one_dof:
            return "the floating-base cycle needs a free-flyer root followed by 1-DoF joints"
        tasks = (*tasks, CoMTask)
    elif model.nq != model.nv:
        return "the model has joints whose configuration is not their velocity (free-flyer, spherical): nq != nv"
    for task in stack.tasks:
        if type(task) not in tasks:
            names = ", ".join(t.__name__ for t in tasks)
            return f"task {task.name!r} is a {type(task).__name__} (compiled: {names})"
        if not task.weight.is_scalar:
            return f"task {task.name!r} has a matrix weight (the compiled cycle takes scalar weights)"
    if len(stack) > 64:
        return "more than 64 tasks"
    return None


def core_model(robot: Robot) -> Any:
    """The robot's Pinocchio model inside the core (serialised once per robot)."""
    from .. import core

    mod = core.require()
    cached = getattr(robot, "_core_model", None)
    if cached is None or cached[0] is not robot.model:
        cached = (robot.model, mod.load_model(robot.model.saveToString()))
        robot._core_model = cached
    return cached[1]


def _spec(core: Any, task: Any) -> Any:
    s = core.TaskSpec()
    s.type = _TYPES[type(task)]
    s.weight = float(task.weight.value)
    if isinstance(task, PostureTask):
        s.rows = [int(i) for i in task.v_indices]
        s.q_rows = [int(i) for i in task.q_indices]
    elif isinstance(task, CoMTask):
        s.rows = [int(i) for i in task.rows]
    else:
        s.frame = int(task.frame_id)
        s.rows = [int(i) for i in task.rows] if isinstance(task, PositionTask) else []
    return s


def _contact_spec(core: Any, contact: Any) -> Any:
    s = core.ContactSpec()
    s.frame = int(contact.frame_id)
    s.kind = 0 if contact.kind == "surface" else 1
    s.points = [float(x) for x in np.asarray(contact.points, dtype=float).ravel()]
    s.mu = float(contact.mu)
    s.f_max = float(contact.f_max)
    return s


class CoreCycle:
    """A controller's compiled cycle: the core object and the binding of its tasks.

    ``options`` is a ``gproj_qp._core.Options`` filled by the controller (mode, limits,
    formulation settings, solver and budget). A floating-base robot gets the core's
    ``WholeBody`` (its stack's contacts too), a fixed base its ``Controller``.
    """

    def __init__(self, ctrl: Any, options: Any) -> None:
        from .. import core

        mod = core.require()
        robot, stack = ctrl.robot, ctrl.stack
        self.tasks = stack.tasks
        specs = [_spec(mod, t) for t in self.tasks]
        if getattr(robot, "floating", False):
            contacts = [_contact_spec(mod, c) for c in stack.contacts]
            self.c = mod.WholeBody(core_model(robot), specs, contacts, options)
        else:
            self.c = mod.Controller(core_model(robot), specs, options)
        self.accel = options.mode == 2
        nt = len(self.tasks)
        self._revs: list[int] = [-1] * nt  # each task's revision when it was handed to the core
        self._seen = -1  # tasks.base.CHANGES when every task was last checked
        self._has_target = [not isinstance(t, OrientationTask) for t in self.tasks]
        self._has_rotation = [isinstance(t, (OrientationTask, PoseTask)) for t in self.tasks]
        self._moving = [False] * nt
        self._moving_tasks: list[tuple[int, Any]] = []
        # views of the core's buffers (sized once, never reallocated): made once, each
        # property read makes a new one (~1-2 us)
        c = self.c
        self.tau, self.E, self.W, self.ddq, self.jacobian, self.active = c.tau, c.E, c.W, c.ddq, c.jacobian, c.active
        if hasattr(c, "forces"):
            self.forces = c.forces
        else:
            self.Y, self.W0, self.Y0 = c.Y, c.W0, c.Y0

    def _bind_task(self, i: int, task: Any) -> None:
        """Hand the core a task's gains, feed-forward and (constant) target."""
        if self.accel and (task.accel_kp is None or task.accel_kd is None):
            task.acceleration(None)  # raises the GainError that names the task
        ff = np.zeros(task.dim) if task.wrench_feedforward is None else task.wrench_feedforward
        self.c.set_gains(
            i,
            np.ascontiguousarray(task.kp.matrix),
            np.ascontiguousarray(task.kd.matrix),
            None if task.accel_kp is None else np.ascontiguousarray(task.accel_kp.matrix),
            None if task.accel_kd is None else np.ascontiguousarray(task.accel_kd.matrix),
            np.ascontiguousarray(ff, dtype=float),
        )
        target = task.target if self._has_target[i] else None
        rotation = task.target_rotation if self._has_rotation[i] else None
        if rotation is not None:
            self.c.set_rotation(i, np.ascontiguousarray(rotation, dtype=float))
        self._moving[i] = target is not None and type(target) is not ConstantTarget
        if target is not None and not self._moving[i]:
            p, v, a = target.sample(0.0)
            self.c.set_target(i, p, v, a)
        self._revs[i] = task._rev
        self._moving_tasks = [(k, t.target) for k, t in enumerate(self.tasks) if self._moving[k]]

    def _rebind(self) -> None:
        """Hand the core every task whose gains or target were replaced since it last saw it."""
        seen = _CHANGES[0]
        revs = self._revs
        for i, task in enumerate(self.tasks):
            if task._rev != revs[i]:
                self._bind_task(i, task)  # may raise (a GainError): then checked again next cycle
        self._seen = seen

    def prepare(self, t: float) -> None:
        """The Python part of a cycle: replaced gains or targets (every setter of a task bumps
        its revision and the count of changes), moving targets sampled at ``t``."""
        if _CHANGES[0] != self._seen:
            self._rebind()
        c = self.c
        for i, target in self._moving_tasks:
            p, v, a = target.sample(t)
            c.set_target(i, p, v, a)

    def run(self, q: np.ndarray, dq: np.ndarray, t: float, alpha: np.ndarray, *contacts: np.ndarray) -> int:
        """One cycle: :meth:`prepare`, then the core's step (its outcome code); a floating
        base's also takes the contacts' activations and which of them are being engaged."""
        if _CHANGES[0] != self._seen:  # prepare(t), inlined: this is the per-cycle path
            self._rebind()
        c = self.c
        for i, target in self._moving_tasks:
            p, v, a = target.sample(t)
            c.set_target(i, p, v, a)
        return c.step(q, dq, alpha, *contacts)

    def kernel(self, q: np.ndarray, dq: np.ndarray, alpha: np.ndarray, *contacts: np.ndarray) -> int:
        """The compiled part alone, on the inputs :meth:`prepare` gave (for the benchmark)."""
        return self.c.step(q, dq, alpha, *contacts)
