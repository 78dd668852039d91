"""The compiled control cycle: one call into the C++ core per cycle.

Where the robot, the stack and the backend allow it (see :func:`unsupported_reason`), a
controller runs its whole cycle in ``gproj_qp._core`` (``cpp/src/controller.cpp``):
Pinocchio's model terms (kinematics, frame Jacobians and drifts, M, h, g), the task terms
and PD laws of :class:`~gproj_qp.PostureTask`, :class:`~gproj_qp.PositionTask`,
:class:`~gproj_qp.OrientationTask` and :class:`~gproj_qp.PoseTask`, the stack's projectors,
and the command: the analytical torque, or the joint bounds and the QP of the ``wrench``
or ``dynamics`` formulation, assembled and solved with ProxQP's dense solver within the
cycle's time budget.

The core samples at the cycle's time t what the stack schedules: the priority matrix
alpha(t) (its eq. 7 transitions), the contacts' activations, and the targets that follow a
:class:`~gproj_qp.MinimumJerk`, :class:`~gproj_qp.Waypoints` or
:class:`~gproj_qp.Lemniscate` (``cpp/src/timeline.cpp``, operation for operation as the
Python references). Python hands the core a schedule again when it changes, and a task's gains and target when a
setter replaces them (one count of changes, :data:`gproj_qp.changes.CHANGES`, checked once
per cycle, then each object's revision); a target of another kind of trajectory is sampled
in Python every cycle. The core writes every result of a cycle into
one buffer, copied once into a new array by the step (:class:`CoreLayout` names its parts). The Python implementation of
the same cycle (the controllers' ``_front_end`` and ``_command``) is the reference; tests
hold both equal along closed-loop runs.

While the compiled cycle runs, ``controller.state`` (a :class:`~gproj_qp.RobotState`) is
not updated: read the model at a state through ``robot.state(q, dq)``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..changes import CHANGES as _CHANGES
from ..tasks.com_task import CoMTask
from ..tasks.orientation_task import OrientationTask
from ..tasks.pose_task import PoseTask
from ..tasks.position_task import PositionTask
from ..tasks.posture_task import PostureTask
from ..trajectories import ConstantTarget, Lemniscate, MinimumJerk, Waypoints, sample_target

if TYPE_CHECKING:
    from ..robot import Robot
    from ..stack import TaskStack

__all__ = ["CoreCycle", "CoreLayout", "core_model", "unsupported_reason"]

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
    s.name = str(contact.name)
    return s


def _path(target: Any) -> tuple[int, list[float], list[float]] | None:
    """A trajectory the core samples itself, as ``Timeline.set_path`` takes it (kind, points,
    times); None for one it does not know (sampled in Python)."""
    kind = type(target)
    if kind is MinimumJerk:
        return 1, [*target.start.tolist(), *target.goal.tolist()], [target.t0, target.duration]
    if kind is Waypoints:
        points = target.start.tolist()
        times: list[float] = []
        for m in target.moves:
            points += m.goal.tolist()
            times += [m.t0, m.duration]
        return 2, points, times
    if kind is Lemniscate:
        points = [*target.center.tolist(), *target.u.tolist(), *target.v.tolist()]
        return 3, points, [target.size, target.period, target.phase, target.t0]
    return None


#: The parts a compiled cycle's output buffer may have (CoreLayout: a slice each, or None).
_PARTS = ("E", "J", "W", "W0", "Y", "Y0", "active", "alpha", "ddq", "forces", "info", "loads", "moved", "s", "tau")


class CoreLayout:
    """Where each result of a compiled cycle lies in the core's one output buffer (slices;
    None for a part the cycle does not have): ``tau``, ``E``, ``W``, ``alpha``, ``info`` (the
    solve's time [s], its iterations and the active rows' count), ``ddq``,
    ``active`` (the QP's rows: -1 lower, 1 upper, 2 both, 0), the wrench formulation's
    ``W0``, the dynamics formulation's ``Y``, ``Y0``, ``J`` (m x nv), a floating base's
    ``forces``, ``s`` (activations), ``loads`` (per contact, the sum of its points' f_z [N]) and
    ``moved`` (1 when an activation differs from the last solved cycle's)."""

    __slots__ = (*_PARTS, "m", "nt", "nv")

    def __init__(self, layout: list[tuple[str, int, int]], nt: int, nv: int, m: int) -> None:
        for name in _PARTS:
            setattr(self, name, None)
        for name, off, size in layout:
            setattr(self, name, slice(off, off + size))
        self.nt, self.nv, self.m = nt, nv, m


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
        self.options = options  # (as built: gproj_qp.export_controller writes them)
        self.stack = stack
        self.tasks = stack.tasks
        specs = [_spec(mod, t) for t in self.tasks]
        self.floating = bool(getattr(robot, "floating", False))
        if self.floating:
            self.contacts = stack.contacts
            contacts = [_contact_spec(mod, c) for c in self.contacts]
            self.c = mod.WholeBody(core_model(robot), specs, contacts, options)
        else:
            self.contacts = ()
            self.c = mod.Controller(core_model(robot), specs, options)
        self.accel = options.mode == 2
        nt = len(self.tasks)
        self._revs: list[int] = [-1] * nt  # each task's revision when it was handed to the core
        self._seen = -1  # changes.CHANGES when every task and schedule was last checked
        self._has_target = [not isinstance(t, OrientationTask) for t in self.tasks]
        self._has_rotation = [isinstance(t, (OrientationTask, PoseTask)) for t in self.tasks]
        self._moving = [False] * nt  # sampled in Python (a trajectory the core does not know)
        self._moving_tasks: list[tuple[int, Any, str]] = []
        self._schedules: tuple = ()  # the schedules the core holds and their revisions
        self.maker: Any = None  # the core's ResultMaker (a fixed base; set by the controller)
        c = self.c
        self.timeline = c.timeline
        # views of the core's buffers (sized once, never reallocated): made once, each
        # property read makes a new one (~1-2 us)
        self.out = c.out
        self.layout = CoreLayout(c.layout, nt, c.nv, c.m)
        self.jacobian = c.jacobian
        self._bind_schedules()

    def _schedule_key(self) -> tuple:
        """The stack's schedules and their revisions (another object or revision: changed)."""
        stack = self.stack
        sch = stack._schedule
        key: tuple = (sch, -1 if sch is None else sch._rev)
        if self.contacts:
            key += tuple(stack._contact_schedules[c.name]._rev for c in self.contacts)
        return key

    def _bind_schedules(self) -> None:
        """Hand the core the stack's priority schedule and its contacts' schedules."""
        tl, stack = self.timeline, self.stack
        sch = stack.schedule
        tl.set_priority(np.ascontiguousarray(sch.initial.values, dtype=float))
        for tr in sch.transitions:
            tl.add_transition(tr.t1, tr.t2, tr.start.values, tr.end.values)
        for k, contact in enumerate(self.contacts):
            cs = stack.contact_schedule(contact.name)
            sw = cs.switches
            tl.set_contact(k, cs.initial, [x.t1 for x in sw], [x.t2 for x in sw], [x.target for x in sw])
        self._schedules = self._schedule_key()

    def _bind_task(self, i: int, task: Any) -> None:
        """Hand the core a task's gains, feed-forward and target (constant, or its path)."""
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
        if task.weight.is_scalar:  # (a matrix weight does not run compiled)
            self.c.set_weight(i, float(task.weight.value))
        target = task.target if self._has_target[i] else None
        rotation = task.target_rotation if self._has_rotation[i] else None
        if rotation is not None:
            self.c.set_rotation(i, np.ascontiguousarray(rotation, dtype=float))
        path = None if target is None or type(target) is ConstantTarget else _path(target)
        self.timeline.set_path(i, *(path or (0, [], [])))
        self._moving[i] = target is not None and type(target) is not ConstantTarget and path is None
        if target is not None and not self._moving[i]:
            p, v, a = target.sample(0.0)  # a path's: overwritten by the core at every cycle
            self.c.set_target(i, np.ascontiguousarray(p, dtype=float), v, a)
        self._revs[i] = task._rev
        self._moving_tasks = [
            (k, t.target, f"task {t.name!r}: target") for k, t in enumerate(self.tasks) if self._moving[k]
        ]

    def _rebind(self) -> None:
        """Hand the core every task whose gains or target were replaced, and every schedule
        that changed, since it last saw them."""
        seen = _CHANGES[0]
        revs = self._revs
        for i, task in enumerate(self.tasks):
            if task._rev != revs[i]:
                self._bind_task(i, task)  # may raise (a GainError): then checked again next cycle
        if self._schedule_key() != self._schedules:
            self._bind_schedules()
        self._seen = seen

    def prepare(self, t: float) -> None:
        """The Python part of a cycle: replaced gains or targets (every setter of a task bumps
        its revision and the count of changes), changed schedules, the targets of trajectories
        the core does not sample, at ``t``."""
        if _CHANGES[0] != self._seen:
            self._rebind()
        c = self.c
        for i, target, name in self._moving_tasks:  # a user's trajectory: its sample checked
            p, v, a = sample_target(target, t, name)
            c.set_target(i, p, v, a)

    def run(self, q: np.ndarray, dq: np.ndarray, t: float, lag: float = 0.0) -> tuple[int, np.ndarray]:
        """One cycle at time ``t`` [s]: :meth:`prepare`, then the core's step: its outcome code
        and a copy of its results' buffer (laid out as :attr:`layout`, the caller's own); a
        floating base's contact schedules are read at ``t - lag``."""
        if self._moving_tasks or _CHANGES[0] != self._seen:
            self.prepare(t)
        if self.floating:
            return self.c.step_out(q, dq, t, lag)
        return self.c.step_out(q, dq, t)

    def kernel(self, q: np.ndarray, dq: np.ndarray, t: float, lag: float = 0.0) -> int:
        """The compiled part alone, on the inputs :meth:`prepare` gave (for the benchmark)."""
        if self.floating:
            return self.c.step_at(q, dq, t, lag)
        return self.c.step_at(q, dq, t)
