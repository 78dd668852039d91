"""What every controller shares: the cycle's front end, typed results and fault handling.

One control cycle (:meth:`Controller.compute`): validate the measured state, update the
:class:`~gproj_qp.state.RobotState` once, read the priority matrix at ``t``, evaluate
every task, recompute every generalized projector, then let the backend turn that into
a torque [N m]. A cycle that cannot produce a finite torque falls back to the safe
torque and is flagged (or raises :class:`~gproj_qp.errors.ControlFault` when
``on_fault="raise"``): NaN is never sent to the plant.

Safe torque: gravity compensation ``g(q)`` at the last valid configuration, clipped to
the torque limits. The plant's own joint damping (the LWR's joint-impedance layer) then
brings the arm to rest.
"""

from __future__ import annotations

import logging
import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..changes import CHANGES as _CHANGES
from ..errors import ControlFault, InputError, NonFiniteError, ShapeError
from ..projector import DEFAULT_RTOL, DEFAULT_SINGULAR_BAND, StackProjector
from ..robot import Robot
from ..stack import TaskStack
from ..state import RobotState
from ..tasks.base import TaskTerms
from ..validation import as_float, readonly

__all__ = ["ControlResult", "Controller", "CycleInputs"]

logger = logging.getLogger(__name__)


def _ro(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.setflags(write=False)
    return v


_F64 = np.dtype(np.float64)
_clock = time.perf_counter
_isfinite = math.isfinite
_hypot = math.hypot
_ARG_ERRORS: tuple[type[BaseException], ...] | None = None
_IMPLAUSIBLE = -5  # the core's code for an implausible state (gproj_qp._core.IMPLAUSIBLE_STATE)


def _core_argument_errors() -> tuple[type[BaseException], ...]:
    """The compiled core's errors for a q or dq of the wrong size or type (read when one is
    raised: only a controller with a compiled cycle calls it, the core then imported)."""
    global _ARG_ERRORS
    if _ARG_ERRORS is None:
        from .. import core

        mod = core.require()
        _ARG_ERRORS = (mod.ArgumentShapeError, mod.ArgumentTypeError)
    return _ARG_ERRORS


def _as_time(t: Any) -> float:
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
        raise InputError(f"t must be a time in seconds (a number), got {t!r}")
    return float(t)


class ControlResult:
    """The output of one control cycle.

    Attributes:
        tau: commanded joint torque [N m].
        status: ``"ok"`` (a QP was solved), ``"unconstrained"`` (QP: no constraint active;
            analytical: always ``"ok"``), or the reason of a fallback.
        fallback: True if ``tau`` is the safe torque (see ``Controller.safe_torque``).
        compute_time, solve_time: wall time of the whole cycle and of the QP solve [s].
        iterations: solver iterations (or active-set passes when no solver ran).
        active: labels of the QP's active constraint rows (``"tau[j2]<="``).
        message: why the cycle failed, in a sentence ('' otherwise).
        task_errors: ``e_i`` per task (task units); task_commands: ``w_i`` [N, N m] or
            ``a_i*`` [m/s^2, rad/s^2]; task_accelerations: the dynamics formulation's
            ``ddq_i`` [rad/s^2] (``ddq = sum P_i ddq_i``).
        ddq: predicted joint acceleration [rad/s^2] (QP backends).
        alpha: the priority matrix used.
        gravity_exceeds: ``(joint, needed [N m], limit [N m])`` for every joint whose
            gravity torque exceeds its limit (the limits cannot hold the robot there).
        task_deviation: which task paid for the limits, and how much (see the property).

    The per-task lists of a compiled cycle are split from its flat arrays on first access.
    """

    # What a compiled cycle's result leaves at its defaults (``_compiled`` sets four
    # attributes; the rest are read from here until a cycle or a user sets them).
    fallback: bool = False
    compute_time: float = 0.0
    _solve_time: float = 0.0
    _iterations: int = 0
    _info: bool = False  # a compiled QP cycle's solve time, iterations and active count: in its buffer
    message: str = ""
    gravity_exceeds: tuple[tuple[str, float, float], ...] = ()
    _active: tuple[str, ...] | None = ()
    _errors: list[np.ndarray] | None = None
    _commands: list[np.ndarray] | None = None
    _task_acc: list[np.ndarray] | None = None
    _ddq: np.ndarray | None = None
    _alpha: np.ndarray | None = None
    _forces: dict[str, np.ndarray] | None = None
    _activation: np.ndarray | None = None
    _flat: tuple[Any, ...] | None = None
    _label_fn: Any = None
    _n_active: int = -1
    _dev_src: tuple[Any, ...] | None = None

    def __init__(
        self,
        tau: np.ndarray,
        status: str,
        fallback: bool = False,
        compute_time: float = 0.0,
        solve_time: float = 0.0,
        iterations: int = 0,
        active: tuple[str, ...] | None = (),
        message: str = "",
        task_errors: list[np.ndarray] | None = None,
        task_commands: list[np.ndarray] | None = None,
        ddq: np.ndarray | None = None,
        task_accelerations: list[np.ndarray] | None = None,
        alpha: np.ndarray | None = None,
        gravity_exceeds: tuple[tuple[str, float, float], ...] = (),
    ) -> None:
        self.tau = tau
        self.status = status
        self.fallback = fallback
        self.compute_time = compute_time
        self.solve_time = solve_time
        self.iterations = iterations
        self._active = active
        self.message = message
        self._errors = task_errors
        self._commands = task_commands
        self._ddq = ddq
        self._task_acc = task_accelerations
        self._alpha = alpha
        self.gravity_exceeds = gravity_exceeds

    @classmethod
    def _compiled(cls, out: np.ndarray, lay: Any, status: str, rows: Any, extra: Any = None) -> ControlResult:
        """A compiled cycle's result from its one buffer ``out`` (a copy of the core's, laid out
        as ``lay``, a :class:`~gproj_qp.controllers.compiled.CoreLayout`): the torque a view of
        it, every other part split from it when first read. ``extra``: a floating base's
        force slices per contact."""
        res = cls.__new__(cls)
        res.tau = out[lay.tau]
        res.status = status
        res._flat = (out, lay, rows, extra)
        return res

    def _read_info(self) -> None:
        """The solve's time, iterations and active count from a compiled cycle's buffer."""
        self._info = False
        f = self._flat
        if f is None or f[1].info is None:
            return
        st, it, na = f[0][f[1].info].tolist()
        self._solve_time, self._iterations = st, int(it)
        if self._label_fn is not None:  # the labels not built yet: their count
            self._n_active = int(na)

    @property
    def solve_time(self) -> float:
        """Wall time of the QP solve [s] (0 when none ran)."""
        if self._info:
            self._read_info()
        return self._solve_time

    @solve_time.setter
    def solve_time(self, value: float) -> None:
        if self._info:
            self._read_info()
        self._solve_time = value

    @property
    def iterations(self) -> int:
        """Solver iterations (or active-set passes when no solver ran)."""
        if self._info:
            self._read_info()
        return self._iterations

    @iterations.setter
    def iterations(self, value: int) -> None:
        if self._info:
            self._read_info()
        self._iterations = value

    def _part(self, name: str) -> np.ndarray | None:
        """Part ``name`` of a compiled cycle's buffer (None: no such part, or not compiled)."""
        f = self._flat
        if f is None:
            return None
        sl = getattr(f[1], name)
        return None if sl is None else f[0][sl]

    @property
    def alpha(self) -> np.ndarray | None:
        """The priority matrix the cycle used (nt x nt)."""
        if self._alpha is None and self._flat is not None:
            lay = self._flat[1]
            a = self._flat[0][lay.alpha].reshape(lay.nt, lay.nt)
            a.setflags(write=False)
            self._alpha = a
        return self._alpha

    @alpha.setter
    def alpha(self, value: np.ndarray | None) -> None:
        self._alpha = value

    @property
    def ddq(self) -> np.ndarray | None:
        """Predicted joint acceleration [rad/s^2] (QP backends; None otherwise)."""
        if self._ddq is None:
            self._ddq = self._part("ddq")
        return self._ddq

    @ddq.setter
    def ddq(self, value: np.ndarray | None) -> None:
        self._ddq = value

    @property
    def contact_forces(self) -> dict[str, np.ndarray] | None:
        """Per contact, its points' forces (k x 3) [N], world axes (a floating base's QP)."""
        if self._forces is None and self._flat is not None and self._flat[3] is not None:
            f = self._part("forces")
            assert f is not None
            self._forces = {name: f[sl].reshape(-1, 3) for name, sl in self._flat[3]}
        return self._forces

    @contact_forces.setter
    def contact_forces(self, value: dict[str, np.ndarray] | None) -> None:
        self._forces = value

    @property
    def activation(self) -> np.ndarray | None:
        """Every contact's activation s_c in [0, 1] (a floating base)."""
        if self._activation is None:
            self._activation = self._part("s")
        return self._activation

    @activation.setter
    def activation(self, value: np.ndarray | None) -> None:
        self._activation = value

    @property
    def task_deviation(self) -> np.ndarray | None:
        """How far the QP moved each task from its unconstrained command, ``(nt, 2)``: per
        task the norm of the change (its units) and that norm relative to the unconstrained
        command's (``inf`` if that was zero and the task was still moved).

        The wrench formulation: ``|w_i - w_i*|`` [N for a position task, N m for the
        posture or an orientation] against ``|w_i*|``. The dynamics formulation: the change
        of the acceleration the task's own joint acceleration produces in it,
        ``|J_i (ddq_i - ddq_i^0)|`` [m/s^2, rad/s^2], against ``|J_i ddq_i^0|``
        (``ddq_i^0``: the unconstrained solution). Zeros for a cycle whose unconstrained
        optimum met every limit; None where no QP decided the torque (the analytical backend,
        a failed cycle, the floating-base controller).
        """
        src = self._dev_src
        if src is None or self.fallback:
            return None
        if src[0] == "c":  # a compiled QP cycle: its buffer holds W and W0, or Y, Y0 and J
            f = self._flat
            assert f is not None
            out_, lay = f[0], f[1]
            if lay.W0 is not None:
                src = ("w", src[1], out_[lay.W], out_[lay.W0])
            else:
                src = ("y", src[1], out_[lay.Y], out_[lay.Y0], out_[lay.J].reshape(lay.m, lay.nv), lay.nv)
        kind, rows = src[0], src[1]
        out = np.zeros((len(rows), 2))
        if kind == "0":
            return out
        cmd, cmd0 = src[2], src[3]
        for i, r in enumerate(rows):
            if kind == "w":
                d, base = cmd[r] - cmd0[r], cmd0[r]
            else:  # "y": per-task joint accelerations (nt * n) and the stacked Jacobian
                J, n = src[4], src[5]
                Ji = J[r]
                base = Ji @ cmd0[i * n : (i + 1) * n]
                d = Ji @ cmd[i * n : (i + 1) * n] - base
            a, b = float(np.sqrt(d @ d)), float(np.sqrt(base @ base))
            out[i, 0] = a
            out[i, 1] = a / b if b > 1e-12 else (0.0 if a <= 1e-12 else np.inf)
        return out

    @property
    def task_errors(self) -> list[np.ndarray]:
        if self._errors is None:
            E = self._part("E")
            self._errors = [] if E is None else [E[r] for r in self._flat[2]]  # type: ignore[index]
        return self._errors

    @task_errors.setter
    def task_errors(self, value: list[np.ndarray]) -> None:
        self._errors = value

    @property
    def task_commands(self) -> list[np.ndarray]:
        if self._commands is None:
            W = self._part("W")
            self._commands = [] if W is None else [W[r] for r in self._flat[2]]  # type: ignore[index]
        return self._commands

    @task_commands.setter
    def task_commands(self, value: list[np.ndarray]) -> None:
        self._commands = value

    @property
    def task_accelerations(self) -> list[np.ndarray] | None:
        if self._task_acc is None:
            Y = self._part("Y")
            if Y is not None:
                n = self._flat[1].nv  # type: ignore[index]
                self._task_acc = [Y[i * n : (i + 1) * n] for i in range(Y.shape[0] // n)]
        return self._task_acc

    @task_accelerations.setter
    def task_accelerations(self, value: list[np.ndarray] | None) -> None:
        self._task_acc = value

    @property
    def active(self) -> tuple[str, ...]:
        if self._label_fn is not None:  # a compiled QP cycle's: labels from its active flags
            self._active = self._label_fn(self._part("active"))
            self._label_fn = None
        return self._active or ()

    @active.setter
    def active(self, value: tuple[str, ...]) -> None:
        self._active = value
        self._label_fn = None
        self._n_active = -1

    @property
    def n_active(self) -> int:
        """How many constraint rows are active (without building their labels)."""
        if self._info:
            self._read_info()
        if self._n_active >= 0 and self._label_fn is not None:
            return self._n_active
        return len(self.active)

    @property
    def ok(self) -> bool:
        return not self.fallback

    def __repr__(self) -> str:
        tau = np.array2string(self.tau, precision=4)
        msg = f", message={self.message!r}" if self.message else ""
        return f"ControlResult(status={self.status!r}, fallback={self.fallback}, tau={tau}{msg})"


@dataclass
class CycleInputs:
    """The front end's products, passed to a backend's :meth:`Controller._command`."""

    state: RobotState
    t: float
    alpha: np.ndarray
    terms: list[TaskTerms]
    jacobian: np.ndarray  #: stacked J, m x n
    projectors: np.ndarray  #: (nt, n, n)
    contacts: Any = None  #: the whole-body backend's contact terms


class Controller(ABC):
    """Base class of the backends.

    Args:
        robot: the robot (its Pinocchio model is the controller's model).
        stack: the task stack (tasks and priority schedule).
        torque_limit_scale: multiplies every joint torque limit (both backends report
            against the scaled limits; only the QP enforces them).
        projector_rtol: relative rank tolerance of the generalized projectors.
        singular_band: relative residual below which a nearly dependent direction's
            weight is ramped to 0 (continuity through singularities; 0 = the paper's
            hard rank decision). See :func:`~gproj_qp.projector.generalized_projector`.
        on_fault: ``"fallback"`` (safe torque, flagged) or ``"raise"``.
        fault_hold_cycles: consecutive failed cycles that repeat the last valid torque
            before the safe torque becomes gravity compensation (see :meth:`safe_torque`).
        kernels: ``"auto"`` (the compiled core if it is installed, else numpy),
            ``"native"`` (require it) or ``"numpy"`` (the reference implementation
            throughout). Both give the same numbers (tested). The compiled projector's
            one-sided Jacobi SVD wins on arm-sized stacks; with many tasks on long
            chains LAPACK's SVD wins (``gproj-qp bench --scaling`` measures the crossover).
        compiled_cycle: run the whole cycle (model, tasks, projectors, command, QP solve)
            in one call into the compiled core (:mod:`gproj_qp.controllers.compiled`):
            ``None`` (default) where the robot, the stack and the backend allow it,
            ``True`` (require it: raise if not), ``False`` (never). Same torques as the
            Python path (tested); :attr:`compiled_cycle` says which runs and
            :attr:`compiled_cycle_reason` why.
        control_dt: the control period [s] (default: the robot's plant step); a
            :class:`~gproj_qp.simulation.Simulation` runs the controller at this period.
        check_gains: at construction, check every task's gains against the robot's inertia
            and ``control_dt`` (:mod:`gproj_qp.gains`): ``"error"`` (default: an unstable
            gain raises :class:`~gproj_qp.errors.GainError` naming the largest stable kd),
            ``"warn"`` (log it and go on) or ``"off"``; then the combined stack, every task's
            stiffness and damping summed through its projector (:meth:`check_gains`). Gains,
            weights and priorities changed later are checked before they are made (a change
            that would be unstable is refused, or logged with ``"warn"``).
    """

    backend = "base"
    #: Whether the backend needs the tasks' drifts dJ dq.
    needs_drift = False
    #: Whether the backend needs M and h every cycle (else only g: the model update
    #: runs the kinematics and the gravity pass, not the whole dynamics).
    needs_dynamics = True

    def __init__(
        self,
        robot: Robot,
        stack: TaskStack,
        *,
        torque_limit_scale: float = 1.0,
        projector_rtol: float = DEFAULT_RTOL,
        singular_band: float = DEFAULT_SINGULAR_BAND,
        on_fault: str = "fallback",
        kernels: str = "auto",
        compiled_cycle: bool | None = None,
        fault_hold_cycles: int = 3,
        control_dt: float | None = None,
        check_gains: str = "error",
    ) -> None:
        if not isinstance(robot, Robot):
            raise InputError(f"robot must be a gproj_qp.Robot, got {robot!r}")
        if not isinstance(stack, TaskStack) or len(stack) == 0:
            raise InputError(f"stack must be a non-empty gproj_qp.TaskStack, got {stack!r}")
        if on_fault not in ("fallback", "raise"):
            raise InputError(f"on_fault must be 'fallback' or 'raise', got {on_fault!r}")
        if kernels not in ("auto", "native", "numpy"):
            from ..errors import UnknownNameError

            raise UnknownNameError(kernels, ("auto", "native", "numpy"), what="kernels option")
        self.kernels = kernels
        if (
            isinstance(fault_hold_cycles, bool)
            or not isinstance(fault_hold_cycles, (int, np.integer))
            or not (0 <= fault_hold_cycles <= 1000)
        ):
            raise InputError(f"fault_hold_cycles must be an integer in [0, 1000], got {fault_hold_cycles!r}")
        self.fault_hold_cycles = int(fault_hold_cycles)
        from ..gains import CHECK_GAINS_MODES

        if check_gains not in CHECK_GAINS_MODES:
            from ..errors import UnknownNameError

            raise UnknownNameError(check_gains, CHECK_GAINS_MODES, what="check_gains mode")
        self.check_gains_mode = check_gains
        #: the control period [s]: the simulation runs the controller at this period
        self.control_dt = as_float(
            robot.dt if control_dt is None else control_dt, "control_dt [s]", low=0.0, low_open=True, high=1.0
        )
        self._last_good_tau: np.ndarray | None = None
        self._fault_streak = 0
        self.robot = robot
        self.stack = stack
        self.nv = robot.nv
        self.nq = robot.nq
        self.n_act = robot.n_joints
        self._shape = (robot.nv,)
        self._qshape = (robot.nq,)
        self.on_fault = on_fault
        self.torque_limit_scale = as_float(torque_limit_scale, "torque_limit_scale", low=0.0, high=10.0, low_open=True)
        self.tau_limit = readonly(robot.tau_max * self.torque_limit_scale)
        self.state = RobotState(robot, dynamics=self.needs_dynamics)
        self.projector = StackProjector(
            stack.block_sizes, robot.nv, rtol=projector_rtol, singular_band=singular_band, backend=kernels
        )
        self._P = np.empty((len(stack), robot.nv, robot.nv))
        self._J = np.empty((stack.dim, robot.nv))
        self._rows = []
        r = 0
        for d in stack.block_sizes:
            self._rows.append(slice(r, r + d))
            r += d
        # where a QP result's task deviation comes from: none (the unconstrained optimum), or
        # a compiled cycle's buffer (ControlResult.task_deviation); made once, shared
        self._dev_unconstrained = ("0", self._rows)
        self._dev_compiled = ("c", self._rows)
        self._safe_q = np.array(robot.q0, dtype=float)  # the last valid cycle's q (Python path)
        self._safe_in_core = False  # True: the last valid cycle was compiled, the core keeps its q
        self._safe_state = RobotState(robot)
        self.cycles = 0
        self.fallbacks = 0
        if compiled_cycle not in (None, True, False):
            raise InputError(f"compiled_cycle must be None, True or False, got {compiled_cycle!r}")
        self._cycle_request = compiled_cycle
        self._cycle: Any = None
        self._last_compiled = False
        self.compiled_cycle_reason = "not set up by this backend"
        self._solver_budget: float | None = None
        self._t_start = 0.0  # when the current cycle started (perf_counter): its budget runs from it

    @property
    def solver_budget(self) -> float | None:
        """Wall-clock budget of one cycle's QP solve [s] (None: no budget; always None for a
        backend without a solver). Setting it applies to both paths, compiled and Python."""
        return self._solver_budget

    @solver_budget.setter
    def solver_budget(self, value: float | None) -> None:
        self._solver_budget = (
            None if value is None else as_float(value, "solver_budget [s]", low=0.0, high=10.0, low_open=True)
        )
        if self._cycle is not None:
            self._cycle.c.budget = -1.0 if self._solver_budget is None else self._solver_budget

    def _prime(self) -> ControlResult:
        """Run one cycle at the robot's ``q0``, at rest, at t = 0 s, without a solver budget,
        and forget it (counters, fault state, the stack's clock): the solver's first cold
        solve and the cycle's first-use costs are paid at set-up, so the first real cycle
        starts warm and within its budget. The solver keeps its warm start (any iterate is a
        valid one; the answer is polished to the exact optimum of its active set)."""
        budget = self._solver_budget
        clock = self.stack._clock
        solves = getattr(self, "solves", 0)
        q0, v0 = np.array(self.robot.q0, dtype=float), np.zeros(self.nv)
        self.solver_budget = None
        try:
            self._cycle_t = 0.0
            res = self._compiled(q0, v0, 0.0) if self._cycle is not None else None
            if res is None:
                res = self._python_cycle(q0, v0, 0.0)
        finally:
            self.solver_budget = budget
            self.stack._clock = clock
            if hasattr(self, "solves"):
                self.solves = solves
        return res

    #: The gain levels this backend uses: "torque" (kp, kd) and/or "acceleration".
    gain_levels: tuple[str, ...] = ("torque",)

    def check_gains(self, mode: str | None = None) -> list:
        """Check the stack's gains against the robot and ``control_dt`` (see
        :mod:`gproj_qp.gains`): each task alone, then the combined stack (the stiffness and
        damping every task applies through its projector, summed) under every priority
        matrix still to come; returns the :class:`~gproj_qp.gains.GainMargin` of every task
        and keeps the combined stack's worst :class:`~gproj_qp.gains.StackMargin` per level
        in :attr:`stack_margins`. ``mode`` defaults to the controller's ``check_gains``.

        It registers the controller with its stack and tasks: from then on every change of a
        gain, a weight or a priority is checked before it is made (refused with a
        :class:`~gproj_qp.errors.GainError` naming the largest stable value if it would make
        the combined stack unstable; logged with ``check_gains="warn"``; not checked with
        ``"off"``; the mode read is :attr:`check_gains_mode` at the time of the change)."""
        from ..gains import check_controller_gains

        margins, self.stack_margins = check_controller_gains(self, mode or self.check_gains_mode)
        return margins

    @property
    def last_jacobian(self) -> np.ndarray:
        """The stacked task Jacobian of the last cycle (``m x n``, read-only view)."""
        J = self._cycle.c.jacobian if self._last_compiled else self._J
        return _ro(J)

    @property
    def last_projectors(self) -> np.ndarray:
        """Every task's projector of the last cycle (``(nt, n, n)``, read-only view)."""
        P = self._cycle.c.projectors if self._last_compiled else self._P
        return _ro(P)

    def cycle_state(self) -> RobotState:
        """The model at the last cycle's measured ``q``, ``dq`` (kinematics: frame poses, the
        centre of mass): :attr:`state` after a cycle of the Python path; after a compiled
        cycle, which leaves :attr:`state` as it was, a state of its own updated here (once
        per cycle)."""
        if not self._last_compiled:
            return self.state
        return self._kinematic_state()

    def _kinematic_state(self) -> RobotState:
        """A kinematic :class:`RobotState` at the compiled cycle's input (once per cycle)."""
        st = getattr(self, "_kin_state", None)
        if st is None:
            st = self._kin_state = RobotState(self.robot, dynamics=False)
            self._kin_cycle = -1
        if self._kin_cycle != self.cycles:
            c = self._cycle.c  # the compiled cycle's input, as the core checked and kept it
            st.update(c.q_in, c.v_in, self._cycle_t, check=False)
            self._kin_cycle = self.cycles
        return st

    @property
    def compiled_cycle(self) -> bool:
        """Whether :meth:`compute` runs the compiled cycle (else the Python path)."""
        return self._cycle is not None

    def _setup_compiled_cycle(self, mode: int | None, why_not: str | None = None) -> None:
        """Build the compiled cycle in ``mode`` (0 analytical, 1 wrench, 2 dynamics) unless
        ``why_not``, the request, the installation or the robot and stack forbid it (the
        reason is kept in :attr:`compiled_cycle_reason`)."""
        from .. import core
        from . import compiled

        reason = None
        if mode is None:
            reason = "this backend has no compiled cycle"
        if reason is None and self._cycle_request is False:
            reason = "disabled (compiled_cycle=False)"
        if reason is None and self.kernels == "numpy":
            reason = "kernels='numpy': the reference implementation runs"
        if reason is None and not core.available():
            reason = core.status()
        if reason is None:
            reason = why_not
        if reason is None:
            reason = compiled.unsupported_reason(self.robot, self.stack)
        self.compiled_cycle_reason = reason or "in use"
        if reason is not None:
            if self._cycle_request is True:
                raise InputError(f"compiled_cycle=True, but the compiled cycle cannot run: {reason}")
            return
        self._cycle = compiled.CoreCycle(self, self._core_options(int(mode)))  # type: ignore[arg-type]
        if not self._cycle.floating:  # the results of the cycles that give a torque, made in the core
            self._cycle.maker = self._result_maker(core.require(), self._cycle.layout)
        self._cycle_built = self._cycle
        self._cycle_solver = getattr(self, "_solver", None)

    @property
    def solver(self) -> Any:
        """The QP solver (QP backends; None otherwise). The compiled cycle solves with its own
        ProxQP, set up from this one: replacing the solver after construction moves the cycle
        to the Python path (:attr:`compiled_cycle_reason` says so) until the original solver
        is set back."""
        return getattr(self, "_solver", None)

    @solver.setter
    def solver(self, value: Any) -> None:
        self._solver = value
        built = getattr(self, "_cycle_built", None)
        if built is not None:
            back = value is self._cycle_solver
            self._cycle = built if back else None
            self.compiled_cycle_reason = (
                "in use"
                if back
                else f"the solver was replaced by {getattr(value, 'name', type(value).__name__)!r} after construction "
                "(the compiled cycle solves with ProxQP): the Python path runs until the original is set back"
            )

    def _core_options(self, mode: int) -> Any:
        """The core's options shared by every backend (mode: 0 analytical, 1 wrench, 2 dynamics)."""
        from .. import core

        mod = core.require()
        o = mod.Options()
        o.mode = mode
        o.rtol = self.projector.rtol
        o.zero_tol = self.projector.zero_tol
        o.band = self.projector.singular_band
        o.tau_limit = np.array(self.tau_limit, dtype=float)
        o.budget = -1.0
        # the plausible states' bounds: the core refuses an implausible state before any
        # model term (IMPLAUSIBLE_STATE); the message is made here (_implausible)
        from .plausibility import BASE_POSITION, QUATERNION_TOLERANCE, UNLIMITED_VELOCITY

        b = self._bounds()
        o.plausible_q_lo, o.plausible_q_hi, o.plausible_v_abs = (
            np.array(x, dtype=float) for x in (b._lo, b._hi, b._v_abs)
        )
        o.plausible_quaternion_tol, o.plausible_base_p, o.plausible_base_v = (
            QUATERNION_TOLERANCE,
            BASE_POSITION,
            UNLIMITED_VELOCITY,
        )
        return o

    def _core_limit_options(self, o: Any) -> None:
        """The QP backends' limits in the core's options: torque limits, the joints' viable
        acceleration bounds (``self.joint_bounds``, a JointLimitBounds or None)."""
        o.torque_limits = self.torque_limits  # type: ignore[attr-defined]
        jb = self.joint_bounds  # type: ignore[attr-defined]
        o.bounds = jb is not None
        if jb is not None:
            o.bound_position = jb.position
            o.bound_velocity = jb.velocity
            o.bound_damped = jb.position_time_constant is not None
            o.q_min = np.array(jb.q_min, dtype=float)
            o.q_max = np.array(jb.q_max, dtype=float)
            o.v_max = np.array(jb.v_max, dtype=float)
            o.a_max = np.array(jb.a_max, dtype=float)
            o.bound_dt = jb.dt
            o.bound_w = jb._w if jb.position_time_constant is not None else 0.0
            o.bound_tau_v = jb.time_constant

    def _core_solver_options(self, o: Any) -> None:
        """The cycle's budget in the core's options."""
        o.budget = -1.0 if self.solver_budget is None else self.solver_budget

    def _result_maker(self, mod: Any, lay: Any) -> Any:
        """The core's ``ResultMaker`` for this backend's results (the attributes its
        :meth:`_compiled_result` gives those of codes 0 and 1: :meth:`_result_spec`), or
        None: every result made by :meth:`_compiled_result`."""
        spec = self._result_spec()
        if spec is None:
            return None
        return mod.ResultMaker(ControlResult, lay, self._rows, None, lay.tau.start, lay.tau.stop - lay.tau.start, *spec)

    def _result_spec(self) -> tuple[Any, ...] | None:
        """What :meth:`_compiled_result` sets on a result of code 0 and of code 1: their
        statuses, their deviation sources (None: left at the default) and the labeller of
        code 1's active rows (None: not set); None: no result made by the core."""
        return None

    def _compiled_result(self, code: int, out: np.ndarray, t: float) -> ControlResult | None:
        """The backend's result of the compiled cycle at ``t`` that ended with ``code`` (the
        core's outcome) and wrote ``out`` (a copy of its results' buffer, this cycle's own),
        or None to run the Python path."""
        raise NotImplementedError

    #: A floating base's contact schedules are read at ``t - _activation_lag`` (its backend
    #: sets it); a fixed base's cycle does not read it.
    _activation_lag = 0.0

    def _compiled(self, q: np.ndarray, dq: np.ndarray, t: float) -> ControlResult | None:
        """One compiled cycle at ``t``: the Python part, the core's step, the backend's result
        (None: run the Python path). :meth:`compute` runs the same steps inline."""
        code, out = self._cycle.run(q, dq, t, self._activation_lag)
        return self._compiled_result(code, out, t)

    # ------------------------------------------------------------------ cycle
    def compute(self, q: np.ndarray, dq: np.ndarray, t: float) -> ControlResult:
        """One control cycle at measured ``q`` [rad], ``dq`` [rad/s] and time ``t`` [s].

        ``q`` and ``dq`` must be real 1-D arrays of ``nq`` and ``nv`` numbers: anything else
        (None, strings, complex or object arrays, wrong shapes) and a non-finite or
        non-numeric ``t`` raise an :class:`~gproj_qp.errors.InputError` (a
        :class:`~gproj_qp.errors.ShapeError` for a shape). A non-finite state, an implausible
        one (far beyond the joint range or velocity limits, a base quaternion that is not a
        unit one: :mod:`~gproj_qp.controllers.plausibility`), a failed solve or any numerical
        fault returns the safe torque, flagged (``fallback=True``) with its reason.
        """
        t_start = self._t_start = _clock()  # the cycle's budget runs from here
        if type(t) is not float:
            t = _as_time(t)
        if not _isfinite(t):
            raise NonFiniteError(f"t must be a finite time [s], got {t}")
        cyc = self._cycle
        why = None
        if cyc is None:  # (the compiled cycle checks the state's plausibility itself)
            q, dq = self._checked_state(q, dq)
            try:  # plausible (see plausibility): one norm bounds every coordinate; the exact check past it
                far = _hypot(*q.tolist(), *dq.tolist()) > self._plausible_radius
            except (AttributeError, TypeError):  # not 1-D arrays of real numbers: said by _checked_state
                far = True
            if far:
                why = self._implausible(q, dq)
        stack = self.stack
        clock = stack._clock
        self.cycles += 1
        if clock is None or t > clock:
            stack._clock = t  # the stack's clock: no transition may start before it
        if why is not None:  # never handed to the core (which would keep it as the last valid q)
            self._last_compiled = False
            return self._finish(self._fault("implausible state", why), q, t, t_start)
        if cyc is not None:
            self._cycle_t = t  # for cycle_state() (the core keeps q and dq)
            # CoreCycle.run, inlined (the per-cycle path): its Python part when there is one
            # (replaced gains or targets, changed schedules, targets sampled in Python), the step
            if cyc._moving_tasks or _CHANGES[0] != cyc._seen:
                cyc.prepare(t)
            try:  # the core reads q and dq where they lie, and checks their sizes and types
                mk = cyc.maker
                if mk is not None:  # the result itself when the cycle gave a torque, else (code, out)
                    r = cyc.c.step_result(q, dq, t, mk)
                elif cyc.floating:
                    r = cyc.c.step_out(q, dq, t, self._activation_lag)
                else:
                    r = cyc.c.step_out(q, dq, t)
            except _core_argument_errors():  # not a float64 array of the size: checked, converted
                self.cycles -= 1
                stack._clock = clock
                q, dq = self._checked_state(q, dq)  # a ShapeError saying what was expected
                q, dq = np.ascontiguousarray(q), np.ascontiguousarray(dq)  # (a strided view: copied)
                self.cycles += 1
                if clock is None or t > clock:
                    stack._clock = t
                r = cyc.run(q, dq, t, self._activation_lag)
            if type(r) is tuple and r[0] == _IMPLAUSIBLE:  # refused before any model term
                q, dq = self._checked_state(q, dq)
                why = self._implausible(q, dq) or cyc.c.message
                self._last_compiled = False
                return self._finish(self._fault("implausible state", why), q, t, t_start)
            if type(r) is tuple:
                res = self._compiled_result(r[0], r[1], t)
            else:
                res = r
                if res._info:  # a QP solved (the core's result says so): counted as _compiled_result does
                    self.solves += 1
            if res is not None:
                self._last_compiled = True
                if res.fallback:
                    return self._finish(res, q, t, t_start)
                self._safe_in_core = True  # the core keeps this cycle's q for the safe torque
                self._last_good_tau = res.tau  # a fresh array of this cycle's own
                self._fault_streak = 0
                res.compute_time = _clock() - t_start
                return res
            # None: a non-finite state or torque, a non-PD M: the Python path diagnoses it
            q, dq = self._checked_state(q, dq)
        self._last_compiled = False
        res = self._python_cycle(q, dq, t)
        return self._finish(res, q, t, t_start)

    #: |(q, dq)| below which every coordinate is plausible (set from the robot's bounds at the
    #: first cycle's exact check: see :mod:`~gproj_qp.controllers.plausibility`)
    _plausible_radius = -1.0
    _state_bounds: Any = None

    def _bounds(self) -> Any:
        b = self._state_bounds
        if b is None:
            from .plausibility import StateBounds

            b = self._state_bounds = StateBounds(self.robot)
            self._plausible_radius = b.radius
        return b

    def _implausible(self, q: np.ndarray, dq: np.ndarray) -> str | None:
        """Why the measured ``q``, ``dq`` (checked arrays) are implausible, or None."""
        return self._bounds().check(q, dq)

    def _checked_state(self, q: Any, dq: Any) -> tuple[np.ndarray, np.ndarray]:
        """``q`` and ``dq`` as float arrays of the robot's shapes, or an InputError (a
        ShapeError for a shape) saying what was expected."""
        # (an identity test first: numpy's float64 dtype is one object; an equal one that is
        # not, or another type, goes through asarray, which returns a float64 array as it is)
        if type(q) is not np.ndarray or q.dtype is not _F64:
            q = self._as_floats(q, "q", "rad")
        if type(dq) is not np.ndarray or dq.dtype is not _F64:
            dq = self._as_floats(dq, "dq", "rad/s")
        if q.shape != self._qshape or dq.shape != self._shape:
            if self.nq == self.nv:
                raise ShapeError(f"q and dq must have shape ({self.nv},), got {q.shape} and {dq.shape}")
            raise ShapeError(
                f"q must have shape ({self.nq},) and dq ({self.nv},) (a floating base: Pinocchio's conventions, "
                f"see Robot.model_state), got {q.shape} and {dq.shape}"
            )
        return q, dq

    def _as_floats(self, x: Any, name: str, unit: str) -> np.ndarray:
        """``x`` as a float array, or an InputError saying what was expected: real numbers
        only (integers are converted; None, strings, booleans, complex and object arrays
        refused: a complex q would lose its imaginary part)."""
        n = self.nq if name == "q" else self.nv
        try:
            a = np.asarray(x)
        except (TypeError, ValueError):  # a ragged list
            a = None
        if a is None or a.dtype.kind not in "fiu":
            kind = type(x).__name__
            if a is not None and isinstance(x, (np.ndarray, list, tuple)):
                kind = f"{'an array' if isinstance(x, np.ndarray) else f'a {kind}'} of dtype {a.dtype}"
            if self.nq != self.nv:  # a floating base
                unit = "base position m, quaternion x y z w, joints rad" if name == "q" else "m/s, rad/s"
            raise InputError(f"{name} must be a real 1-D array of {n} floats [{unit}], got {kind}: {x!r:.80}") from None
        return a.astype(float, copy=False)

    def _python_cycle(self, q: np.ndarray, dq: np.ndarray, t: float) -> ControlResult:
        """The reference implementation of one cycle."""
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            return self._fault("non-finite state", "the measured q or dq contains NaN or inf")
        try:
            inputs = self._front_end(q, dq, t)
            for tt in inputs.terms:  # a non-finite target or term: say which task, compute nothing
                if not (np.isfinite(tt.error).all() and np.isfinite(tt.error_rate).all()):
                    status, message = self._diagnose(inputs)
                    return self._fault(status, message, inputs)
            with np.errstate(all="ignore"):  # an overflow shows as a non-finite torque below
                result = self._command(inputs)
        except FloatingPointError as exc:  # pragma: no cover - numpy set to raise by a user
            return self._fault("numerical error", str(exc))
        except np.linalg.LinAlgError as exc:
            return self._fault("numerical error", f"a mass or task matrix is not positive definite ({exc})")
        # NaN or inf anywhere upstream (a target, a gain, a Jacobian) reaches the torque;
        # one check on the way out, and a diagnosis only when it fails
        if not result.fallback and not np.isfinite(result.tau).all():
            status, message = self._diagnose(inputs)
            return self._fault(status, message, inputs)
        result.task_errors = [tt.error for tt in inputs.terms]
        result.alpha = inputs.alpha
        return result

    def _finish(self, res: ControlResult, q: np.ndarray, t: float, t_start: float) -> ControlResult:
        """The fault policy, applied to every cycle's outcome whichever path produced it."""
        if res.fallback:
            self.fallbacks += 1
            res.tau = self.safe_torque()
            self._fault_streak += 1
            if self.on_fault == "raise":
                res.compute_time = time.perf_counter() - t_start
                raise ControlFault(f"control cycle at t = {t:.4f} s failed ({res.status}): {res.message}", result=res)
        else:
            self._safe_q[:] = q
            self._safe_in_core = False
            self._last_good_tau = res.tau  # a fresh array of this cycle's own
            self._fault_streak = 0
        res.compute_time = time.perf_counter() - t_start
        return res

    def _diagnose(self, inputs: CycleInputs) -> tuple[str, str]:
        """Which input made the torque non-finite."""
        for name, terms in zip(self.stack.names, inputs.terms):
            if not (np.all(np.isfinite(terms.error)) and np.all(np.isfinite(terms.error_rate))):
                return "non-finite task", f"task {name!r} gave a non-finite error (check its target)"
            if not np.all(np.isfinite(terms.jacobian)):
                return "non-finite task", f"task {name!r} gave a non-finite Jacobian"
        return "non-finite command", "the backend produced a non-finite torque (check gains and model)"

    def _front_end(self, q: np.ndarray, dq: np.ndarray, t: float) -> CycleInputs:
        st = self.state
        st.update(q, dq, t, check=False)
        alpha = self.stack.alpha_at(t)
        terms = self.stack.evaluate(st, t, with_drift=self.needs_drift)
        J = self._J
        for sl, tt in zip(self._rows, terms):
            J[sl] = tt.jacobian
        P = self.projector.compute_unchecked(J, alpha, out=self._P)
        return CycleInputs(st, t, alpha, terms, J, P)

    @property
    def constraint_labels(self) -> tuple[str, ...]:
        """The names of the constraint rows a QP backend may report active
        (``ControlResult.active`` holds them with ``>=`` or ``<=``); none here."""
        return ()

    @abstractmethod
    def _command(self, inputs: CycleInputs) -> ControlResult:
        """Turn the cycle's inputs into a torque."""

    # ------------------------------------------------------------------ faults
    def safe_torque(self) -> np.ndarray:
        """The torque a failed cycle sends [N m].

        For the first ``fault_hold_cycles`` consecutive failed cycles, the last valid
        cycle's torque (it was within every limit one period ago, and a single late or
        failed cycle then causes no jump); after that, gravity compensation at the last
        valid configuration, clipped to the torque limits (the plant's joint damping then
        brings the arm to rest). Before any valid cycle: gravity compensation at ``q0``.
        """
        if self._last_good_tau is not None and self._fault_streak < self.fault_hold_cycles:
            return self._last_good_tau.copy()
        st = self._safe_state
        q = self._cycle_built.c.q_safe if self._safe_in_core else self._safe_q
        st.update(q, np.zeros(self.nv), check=False)
        return np.clip(st.gravity, -self.tau_limit, self.tau_limit)

    def _fault(self, status: str, message: str, inputs: CycleInputs | None = None) -> ControlResult:
        logger.warning("control fault (%s): %s; sending the safe torque", status, message)
        res = ControlResult(np.zeros(self.n_act), status=status, fallback=True, message=message)
        if inputs is not None:
            res.task_errors = [tt.error for tt in inputs.terms]
            res.alpha = inputs.alpha
        return res

    def reset(self) -> None:
        """Forget solver warm starts, counters and the last valid torque (the stack is left as is)."""
        self.cycles = 0
        self.fallbacks = 0
        self._safe_q[:] = self.robot.q0
        self._safe_in_core = False
        self._last_good_tau = None
        self._fault_streak = 0

    def describe(self) -> str:
        return f"{self.backend} controller, torque limits x{self.torque_limit_scale:g}"
