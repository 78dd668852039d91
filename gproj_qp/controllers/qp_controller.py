r"""The QP backend: the generalized projector inside a QP with torque and joint limits.

Two formulations (SPEC section 3), both over the same robot and task stack as the
analytical backend:

``wrench`` (default) -- constrained eq. 5. Variables: the task wrenches
:math:`x = [w_1; \dots; w_{n_t}]`.

.. math::
    \min_x \sum_i \|w_i - w_i^*\|^2_{W_i}
    \quad\text{s.t.}\quad
    \tau(x) = g + \sum_i P_i J_i^T w_i \in [-\tau_{max}, \tau_{max}],\quad
    \ddot q(x) = \tilde M^{-1}(\tau(x) - h - D\dot q) \in [\ddot q_{lo}, \ddot q_{hi}]

With no active constraint the solution is :math:`w = w^*` and the torque is eq. 5
exactly (no regulariser bias).

``dynamics`` -- GHC with the full model. Variables: one joint acceleration per task
:math:`\ddot q_i` (the joint acceleration :math:`\ddot q = \sum_i P_i \ddot q_i` and the
torque :math:`\tau = \tilde M \ddot q + h + D\dot q` are eliminated, which is the same
problem with fewer variables).

.. math::
    \min \sum_i \|J_i \ddot q_i + \dot J_i \dot q - a_i^*\|^2_{W_i} + \epsilon \|N_i \ddot q_i\|^2

subject to the same torque and joint bounds. Unconstrained, with isotropic task weights
(or full-row-rank tasks), :math:`\ddot q = \sum_i P_i J_i^+ (a_i^* - \dot J_i \dot q)`,
and strict priorities hold at the acceleration level (:math:`J_j P_i = 0`). Near a
singularity of a task (a singular value below ``singularity_band`` = 10 % of its largest),
that direction is damped selectively, so that the pseudo-inverse never blows up; away from
singularities :math:`J_i^+` is exact.

Model: :math:`\tilde M = M + dt\,D` -- the plant integrates its joint damping ``D``
implicitly over the control period ``dt`` (MuJoCo ``implicitfast``), and the prediction
uses that same discrete model (``implicit_damping=True``); with ``False``,
:math:`\tilde M = M`.

Joint position and velocity limits enter as bounds on the predicted acceleration
(:class:`~gproj_qp.controllers.joint_limits.JointLimitBounds`, viability after Del
Prete 2018), each softened by one slack variable with a large quadratic weight
(``slack_weight`` = 1e6 times the largest task weight) so that the QP stays feasible
when the torque limits cannot deliver the deceleration. While they can, the slack only
relaxes a bound by its multiplier over that weight: on the LWR a joint pushed into its
limit stops within ~1e-9 rad of it. Torque limits are hard.

Task weights (``W_i``): in the ``wrench`` formulation a deviation ``dw_i`` is measured
by the change of joint acceleration it causes, in the kinetic-energy metric (Gauss's
principle of least constraint): ``W_i ~ (P_i J_i^T)^T M~^-1 (P_i J_i^T)``. The units are
then the same for every task, a constraint is met by the smallest change of motion, and
neither a low-priority wrench whose projector maps it to large null-space torques nor a
light joint (the LWR's wrist: 7e-5 kg m^2) absorbs it. ``wrench_metric="torque"`` or
``"wrench"`` select the plain torque or task-space metrics. In both formulations the weight
is multiplied by a priority factor
``priority_weight_ratio ** e_i``, ``e_i = clip((r_i - r_max) / 2, -4, 0) - min_k e_k``,
where ``r_i`` is the task's hierarchy rank (:func:`~gproj_qp.projector.hierarchy_rank`): in a strict ladder
each level weighs ``priority_weight_ratio`` times the level below, so when limits bind
the lower tasks give way first. The factor is continuous in ``alpha``.

An infeasible or failed QP never ends a run: the cycle returns the safe torque, flagged
(``fallback=True``), unless ``on_fault="raise"``.

Lexicographic mode (``priority_mode="lexicographic"``). The weighted mode meets a binding
limit by trading every task's deviation at once, so a higher task can still give way to a
lower one. The lexicographic mode solves the strict levels of the priority matrix
(:meth:`~gproj_qp.priority.PriorityMatrix.levels`) one after the other: level ``k``
minimises its own tasks' cost (the same blocks of the objective; tasks sharing a level, a
soft pair say, keep the weighted factors between them) subject to every constraint, with
the levels above fixed at their optimum and the levels below free. What the levels below
can do enters as ``U y`` (``U``: an orthonormal basis of their constraint columns), with a
cost ``lexicographic_regularisation`` times what the same effect costs through the level's
own variables, so that each level's problem is strictly convex; its optimum is unique and
fixed before the next level. Unconstrained (no limit binding), every level's optimum is its
unconstrained command and the torque is the weighted mode's exactly.

During a transition the matrix is soft and a cascade is not defined by it. The mode then
uses the two ends: with ``A(t) = (1 - s) A_0 + s A_1`` (eq. 7; with overlapping transitions
the ``2^k`` combinations of their ends, :meth:`~gproj_qp.transitions.PrioritySchedule.vertices_at`),
each end's strict controller is solved on its own projectors, and the torques are blended
with the weights ``1 - s`` and ``s``. Each end meets every limit and the limits are convex
in the torque, so the blend meets them; it is exactly lexicographic at both ends of the
transition and as continuous in time as each cascade is in the state. This differs from
the weighted mode's transition (which interpolates the projectors themselves): unconstrained,
a lexicographic transition is the blend of the two strict analytical torques. A cascade
itself is not continuous everywhere: when an active constraint of a higher level is
released, what the lower levels may use changes at once (measured on
``icra2015-tight-limits``: a torque step of 2.7 N m against the weighted mode's 0.1 N m;
the README gives the figures).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ..errors import InputError
from ..projector import hierarchy_rank
from ..validation import as_float, as_matrix, as_vector, readonly
from .base import Controller, ControlResult, CycleInputs
from .joint_limits import JointLimitBounds
from .qp_problem import (
    QPProblem,
    QPSolution,
    active_labels_of,
    active_rows_of,
    active_set_solve,
    conflicting_set,
    elastic_check,
)
from .solvers import DualActiveSetSolver, QPSolver, default_solver, make_solver

_SOLVER_FAILED = -4  # the core's code for a failed solve (gproj_qp._core.SOLVER_FAILED)

#: Wall-clock budget of one compiled cycle [s], from its start to its torque: half of the
#: LWR's 1 ms control period.
DEFAULT_SOLVER_BUDGET = 5e-4
#: The default budget of a cycle on the Python path [s] (the reference implementation,
#: 0.2-0.5 ms a cycle on the LWR before its solve: not a 1 kHz controller).
REFERENCE_SOLVER_BUDGET = 5e-3
#: The lexicographic cascade's default budget [s]: it runs in the Python path, one QP per
#: strict level, two cascades in a transition (p99 ~3.5 ms on binding states of the LWR,
#: gproj-qp bench; over 5 ms in 5 % of the cycles of a fast transition): a stall guard, not
#: a real-time bound (a cascade out of its budget fails the cycle, see QPController)
LEXICOGRAPHIC_SOLVER_BUDGET = 2e-2
_DEFAULT_BUDGET: Any = object()  # "not given": the priority mode's default

__all__ = [
    "DEFAULT_SOLVER_BUDGET",
    "FORMULATIONS",
    "LEXICOGRAPHIC_SOLVER_BUDGET",
    "PRIORITY_MODES",
    "REFERENCE_SOLVER_BUDGET",
    "LinearConstraint",
    "QPController",
]

FORMULATIONS = ("wrench", "dynamics")
PRIORITY_MODES = ("weighted", "lexicographic")
#: relative weight of the levels below the one being solved in a lexicographic cascade
#: (they are free variables there; the weight only makes the level's problem strictly convex)
LEXICOGRAPHIC_LOWER_WEIGHT = 1e-9
WRENCH_METRICS = ("acceleration", "torque", "wrench")


@dataclass(frozen=True)
class LinearConstraint:
    """A user constraint ``lower <= E v <= upper`` on ``v = ddq`` [rad/s^2] or ``v = tau`` [N m]."""

    name: str
    on: str
    E: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def make(cls, name: str, on: str, E: Any, lower: Any, upper: Any, n: int) -> LinearConstraint:
        if on not in ("ddq", "tau"):
            raise InputError(f"constraint {name!r}: 'on' must be 'ddq' or 'tau', got {on!r}")
        E = as_matrix(E, (None, n), f"constraint {name!r}: E")
        k = E.shape[0]
        lo = as_vector(lower, k, f"constraint {name!r}: lower", finite=False, allow_scalar=True)
        hi = as_vector(upper, k, f"constraint {name!r}: upper", finite=False, allow_scalar=True)
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
            raise InputError(f"constraint {name!r}: need lower <= upper (no NaN)")
        return cls(name, on, readonly(E), readonly(lo), readonly(hi))


def default_joint_deceleration(robot: Any, tau_limit: np.ndarray, cap: float = 10.0, share: float = 0.25) -> np.ndarray:
    """A deceleration [rad/s^2] each joint can surely get: ``min(cap, share * tau_lim / M_jj(q0))``."""
    st = robot.state(robot.q0)
    Mjj = np.diag(st.mass_matrix) + robot.armature
    return np.minimum(cap, share * tau_limit / Mjj)


class QPController(Controller):
    """The generalized projector in a QP with torque and joint limits.

    Args:
        robot, stack: as for every backend.
        formulation: ``"wrench"`` (default) or ``"dynamics"``.
        solver: a name accepted by :func:`~gproj_qp.controllers.solvers.make_solver`.
        torque_limits, position_limits, velocity_limits: switch each constraint.
        constraints: extra :class:`LinearConstraint` on ``ddq`` or ``tau``.
        joint_deceleration: deceleration [rad/s^2] kept available to stop a joint before
            its limit (scalar or per joint; default from the torque limits and M(q0)).
        joint_limit_margin: distance [rad] kept from the position limits.
        joint_bound_time_constant: time constant [s] with which a joint may approach its
            velocity limit or braking curve (see ``JointLimitBounds``; the control period
            gives the hard one-step bound).
        position_limit_time_constant: time constant [s] of the critically damped approach
            to a position limit (``None``: the one-step viability bound alone, whose
            sensitivity to position noise is ``1/dt^2``).
        priority_weight_ratio: weight ratio between consecutive strict levels (>= 1).
        nullspace_regularisation: ``epsilon`` of the dynamics formulation, relative to each
            task's curvature ``trace(J_i^T W_i J_i) / m_i``.
        task_damping: ``lambda^2`` added to each task's Hessian (dynamics; uniform damped
            least squares; 0 keeps the closed form exact).
        singularity_band: dynamics formulation: relative singular value (of each task's
            Jacobian, against its largest) below which a direction is damped selectively
            (gain ``s / eps^2`` instead of ``1 / s``). Away from singularities the closed
            form ``J^+`` is exact; 0 disables the damping.
        slack_weight: quadratic weight of the joint-bound slacks, relative to the
            largest task weight.
        wrench_metric: how the wrench formulation measures a task's deviation
            ``w_i - w_i*``: ``"acceleration"`` (default: by the joint acceleration it
            changes, kinetic-energy metric), ``"torque"`` (by the joint torque) or
            ``"wrench"`` (in task units, weighted by the task weight).
        wrench_regularisation: relative weight of the plain wrench deviation added to the
            torque metric.
        solver_eps: absolute tolerance of the solver.
        skip_solve_when_feasible: if the unconstrained optimum satisfies every
            constraint it is returned without calling the solver (it *is* the QP's
            solution, exactly).
        warm_active_set: before calling the solver, try the previous cycle's active set:
            the exact optimum with those rows held (an equality-constrained QP) is the QP's
            solution when it meets the KKT conditions, which are checked; consecutive cycles
            rarely change it. Every solver's answer is also polished to the exact optimum
            of its active set, so that the result does not depend on the solver's tolerance.
        solver_max_iter: ProxQP's cap on outer iterations of a cold solve (a warm solve
            gets ``solver_max_iter // 4``); the inner iterations per outer one are capped
            too (``ProxQPSolver.max_iter_in``), so a solve's work is bounded.
        priority_mode: ``"weighted"`` (default: one QP, each strict level weighing
            ``priority_weight_ratio`` times the level below) or ``"lexicographic"`` (a
            cascade: each strict level optimal under the limits given the levels above;
            see the module's documentation). The lexicographic mode runs in the Python path.
        cascade_solver: the solver of the cascade's levels (default ``"quadprog"``: a dual
            active-set method, robust on the levels' badly scaled problems; ProxQP often
            fails to converge on them).
        lexicographic_regularisation: in a level's problem, the weight of what the levels
            below can do (relative to the same effect bought with the level's own
            variables); it only makes the problem strictly convex. The level's optimum is
            exact to about this relative amount; smaller is stricter, larger is smoother
            (a lexicographic optimum can jump when the active set changes). The cascade
            checks ``solver_budget`` after each level: out of it, the cycle fails (the safe
            torque, flagged; counted in ``cascades_stopped``); a level's solve itself
            (quadprog, a finite active-set method) is not interrupted.
        solver_budget: wall-clock budget of one cycle [s], from the start of
            :meth:`compute` to its torque (default 0.5 ms, half of the LWR's control period,
            where the compiled cycle runs; 5 ms on the Python path, the reference
            implementation; 20 ms in the lexicographic mode, a stall guard for its Python
            cascade; ``None``: none). The solver reads the clock at every step: a solve that
            has not converged when it runs out stops, and the cycle sends the safe torque,
            flagged (status ``"qp failed (budget exceeded)"``), and says why. An infeasible
            problem is certified at once (``"qp failed (infeasible)"``, with the rows that
            conflict); joint bounds and user constraints that no torque within the limits can
            meet are relaxed instead (``"limited"``).

    Other options of every backend (``torque_limit_scale``, ``singular_band``,
    ``compiled_cycle``, ...) are those of
    :class:`~gproj_qp.controllers.base.Controller`.
    """

    backend = "qp"

    def __init__(
        self,
        robot: Any,
        stack: Any,
        *,
        formulation: str = "wrench",
        solver: str | QPSolver | None = None,
        torque_limits: bool = True,
        position_limits: bool = True,
        velocity_limits: bool = True,
        constraints: Sequence[LinearConstraint] = (),
        joint_deceleration: Any = None,
        joint_limit_margin: float = 0.0,
        joint_bound_time_constant: float = 0.02,
        position_limit_time_constant: float | None = 0.05,
        implicit_damping: bool = True,
        priority_weight_ratio: float = 10.0,
        nullspace_regularisation: float = 1.0,
        task_damping: float = 0.0,
        singularity_band: float = 0.1,
        slack_weight: float = 1e6,
        wrench_metric: str = "acceleration",
        wrench_regularisation: float = 1e-3,
        solver_eps: float = 1e-9,
        solver_max_iter: int = 200,
        solver_budget: Any = _DEFAULT_BUDGET,
        skip_solve_when_feasible: bool = True,
        warm_active_set: bool = True,
        priority_mode: str = "weighted",
        cascade_solver: str | QPSolver = "quadprog",
        lexicographic_regularisation: float = LEXICOGRAPHIC_LOWER_WEIGHT,
        **kwargs: Any,
    ) -> None:
        if getattr(robot, "floating", False):
            raise InputError(
                f"QPController is the fixed-base QP; {robot.name!r} has a floating base: make_controller('qp', ...) "
                "builds the whole-body controller (gproj_qp.controllers.wholebody) for it"
            )
        super().__init__(robot, stack, **kwargs)
        if formulation not in FORMULATIONS:
            from ..errors import UnknownNameError

            raise UnknownNameError(formulation, FORMULATIONS, what="formulation")
        self.formulation = formulation
        self.needs_drift = formulation == "dynamics"
        if formulation == "dynamics":
            missing = [t.name for t in stack.tasks if t.accel_kp is None or t.accel_kd is None]
            if missing:
                from ..errors import GainError

                raise GainError(
                    f"the 'dynamics' formulation needs acceleration gains (accel_kp [1/s^2], accel_kd [1/s]) on "
                    f"every task; task(s) {missing} have none (or use formulation='wrench')"
                )
        self.gain_levels = ("acceleration",) if formulation == "dynamics" else ("torque",)
        if (
            isinstance(solver_max_iter, bool)
            or not isinstance(solver_max_iter, (int, np.integer))
            or solver_max_iter < 1
        ):
            raise InputError(f"solver_max_iter must be a positive integer, got {solver_max_iter!r}")
        self.solver = (
            solver
            if isinstance(solver, QPSolver)
            else make_solver(
                default_solver() if solver is None else solver,
                eps=as_float(solver_eps, "solver_eps", low=0.0, low_open=True),
                max_iter=int(solver_max_iter),
            )
        )
        default_budget = solver_budget is _DEFAULT_BUDGET
        if default_budget:
            lexicographic = priority_mode == "lexicographic"
            solver_budget = LEXICOGRAPHIC_SOLVER_BUDGET if lexicographic else DEFAULT_SOLVER_BUDGET
        self.solver_budget = solver_budget
        self.torque_limits = bool(torque_limits)
        self.dt = self.control_dt  # the joint bounds and the implicit damping model use it
        n = robot.nv
        if joint_deceleration is None:
            a_max = default_joint_deceleration(robot, self.tau_limit)
        else:
            a_max = as_vector(joint_deceleration, n, "joint_deceleration", allow_scalar=True)
        self.joint_bounds: JointLimitBounds | None = None
        if position_limits or velocity_limits:
            self.joint_bounds = JointLimitBounds(
                robot.q_min,
                robot.q_max,
                robot.v_max,
                a_max,
                self.dt,
                margin=as_float(joint_limit_margin, "joint_limit_margin", low=0.0),
                position=position_limits,
                velocity=velocity_limits,
                time_constant=max(as_float(joint_bound_time_constant, "joint_bound_time_constant", low=0.0), self.dt),
                position_time_constant=None
                if position_limit_time_constant is None
                else as_float(position_limit_time_constant, "position_limit_time_constant", low=0.0, low_open=True),
            )
        self.constraints = tuple(constraints)
        for c in self.constraints:
            if not isinstance(c, LinearConstraint) or c.E.shape[1] != n:
                raise InputError(f"constraints must be LinearConstraint on {n} joints, got {c!r}")
        self.damping = robot.damping.copy()
        self.implicit_damping = bool(implicit_damping)
        self.priority_weight_ratio = as_float(priority_weight_ratio, "priority_weight_ratio", low=1.0)
        self.nullspace_regularisation = as_float(
            nullspace_regularisation, "nullspace_regularisation", low=0.0, low_open=True
        )
        self.task_damping = as_float(task_damping, "task_damping", low=0.0)
        self.singularity_band = as_float(singularity_band, "singularity_band", low=0.0, high=1.0)
        self.slack_weight = as_float(slack_weight, "slack_weight", low=0.0, low_open=True)
        if wrench_metric not in WRENCH_METRICS:
            from ..errors import UnknownNameError

            raise UnknownNameError(wrench_metric, WRENCH_METRICS, what="wrench metric")
        self.wrench_metric = wrench_metric
        self.wrench_regularisation = as_float(wrench_regularisation, "wrench_regularisation", low=0.0, low_open=True)
        self.skip_solve_when_feasible = bool(skip_solve_when_feasible)
        self.warm_active_set = bool(warm_active_set)
        if priority_mode not in PRIORITY_MODES:
            from ..errors import UnknownNameError

            raise UnknownNameError(priority_mode, PRIORITY_MODES, what="priority mode")
        self.priority_mode = priority_mode
        self._level_cache: dict[bytes, tuple[tuple[int, ...], ...]] = {}
        #: cascades stopped after a level because the cycle's solver_budget ran out (those
        #: cycles failed: safe torque); and cascades whose lower level failed on rounding
        #: (the level above's answer kept; see _cascade)
        self.cascades_stopped = 0
        self.cascades_rescued = 0
        self.lexicographic_regularisation = as_float(
            lexicographic_regularisation, "lexicographic_regularisation", low=0.0, low_open=True, high=1.0
        )
        self.cascade_solver = (
            cascade_solver
            if isinstance(cascade_solver, QPSolver)
            else make_solver(
                cascade_solver, eps=float(getattr(self.solver, "eps", solver_eps)), max_iter=int(solver_max_iter)
            )
        )
        self.joint_names = robot.joint_names
        self.last_problem: QPProblem | None = None
        self._infeasible_problem: QPProblem | None = None
        self.solves = 0
        self._warm: dict[Any, np.ndarray] = {}  # the last solve's active set, per problem (cascade levels)
        self._eye = np.eye(n)
        self._zero_n = np.zeros(n)
        self._dt_D = self.dt * np.diag(self.damping)
        self._factors_key: bytes | None = None
        self._factors = np.ones(len(stack))
        self._problems: dict[tuple[int, bool], QPProblem] = {}
        #: the user constraints' rows: each has a slack, like the joint bounds (after theirs)
        self._nu = sum(c.E.shape[0] for c in self.constraints)
        self._slack_names = tuple(f"slack[{j}]" for j in self.joint_names)
        self._user_slack_names = tuple(f"slack[{c.name}][{k}]" for c in self.constraints for k in range(c.E.shape[0]))
        self._wrench_vars = tuple(f"w_{t.name}[{k}]" for t in stack.tasks for k in range(t.dim))
        self._dynamics_vars = tuple(f"ddq_{t.name}[{j}]" for t in stack.tasks for j in self.joint_names)
        # the gains, once every option they depend on is set (task_damping, singularity_band...)
        self.gain_margins = self.check_gains()
        why_not = None
        if self.priority_mode == "lexicographic":
            why_not = "priority_mode='lexicographic' runs in the Python path"
        elif self.formulation == "wrench" and self.wrench_metric != "acceleration":
            why_not = f"wrench_metric={self.wrench_metric!r} runs in the Python path"
        elif self.formulation == "dynamics" and self.task_damping != 0.0:
            why_not = "task_damping != 0 runs in the Python path"
        elif type(self.solver) is not DualActiveSetSolver:  # a subclass may solve differently
            why_not = (
                f"the solver {self.solver.name!r} runs in the Python path (the compiled cycle solves with its "
                "dual active-set solver, 'gi')"
            )
        self._setup_compiled_cycle(1 if self.formulation == "wrench" else 2, why_not)
        if default_budget and self._cycle is None and self.priority_mode == "weighted":
            self.solver_budget = REFERENCE_SOLVER_BUDGET
        self._prime()  # the first cycle must not pay for the first cold solve and first-use costs

    def _core_options(self, mode: int) -> Any:
        from .. import core

        mod = core.require()
        o = super()._core_options(mode)
        self._core_limit_options(o)
        o.damping = np.array(self.damping, dtype=float)
        o.control_dt = self.dt
        o.implicit_damping = self.implicit_damping
        o.priority_weight_ratio = self.priority_weight_ratio
        o.nullspace_regularisation = self.nullspace_regularisation
        o.singularity_band = self.singularity_band
        o.wrench_regularisation = self.wrench_regularisation
        o.slack_weight = self.slack_weight
        cons = []
        for c in self.constraints:
            uc = mod.UserConstraint()
            uc.name, uc.on = c.name, 1 if c.on == "tau" else 0
            uc.E, uc.lower, uc.upper = np.array(c.E, dtype=float), np.array(c.lower), np.array(c.upper)
            cons.append(uc)
        o.constraints = cons
        o.skip_solve_when_feasible = self.skip_solve_when_feasible
        o.warm_active_set = self.warm_active_set
        self._core_solver_options(o)
        return o

    def _compiled_result(self, code: int, out: np.ndarray, t: float) -> ControlResult | None:
        cyc = self._cycle
        c = cyc.c
        if code == _SOLVER_FAILED:
            self.solves += 1
            lay = cyc.layout
            W, E = out[lay.W], out[lay.E]
            res = ControlResult(
                out[lay.tau],
                status=c.status,
                fallback=True,
                solve_time=c.solve_time,
                iterations=c.iterations,
                message=c.message,
                task_commands=[W[r] for r in self._rows],
                gravity_exceeds=self.gravity_exceeds(c.gravity),
            )
            res.task_errors = [E[r] for r in self._rows]
            res.alpha = out[lay.alpha].reshape(lay.nt, lay.nt)
            return res
        if code < 0:
            return None  # a non-finite state or torque, M~ not PD: the Python path reports it
        res = ControlResult._compiled(out, cyc.layout, "unconstrained" if code == 0 else c.status, self._rows)
        res._dev_src = self._dev_unconstrained if code == 0 else self._dev_compiled
        if code >= 1:  # solved (2: limited, joint bounds relaxed: the message says which)
            self.solves += 1
            res._info = True  # solve time, iterations, active count: read from the buffer when asked
            res._label_fn = self._core_labels
            if code == 2:
                res.message = c.message
                res.gravity_exceeds = self.gravity_exceeds(c.gravity)
        return res

    def _result_spec(self) -> tuple[Any, ...]:
        # the labels of the core's QP rows, as its options were set (the same function for the
        # results the core makes and those made above)
        self._core_labels = functools.partial(
            active_labels_of, self._labels(self.torque_limits, self.joint_bounds is not None)
        )
        return ("unconstrained", "ok", self._dev_unconstrained, self._dev_compiled, self._core_labels)

    def explain_infeasible(self, q: Any, dq: Any, t: float) -> str:
        """Why the QP at state ``(q, dq)`` and time ``t`` [s] has no solution, or why its cycle
        is ``"limited"`` (its rows held without their slacks have none): the smallest set of
        its constraints that cannot hold together (:func:`~gproj_qp.controllers.qp_problem.conflicting_set`),
        in a sentence naming each constraint, its bound and what can be changed; '' if the
        constraints can hold there. A diagnosis, outside the control loop: it rebuilds the
        cycle's problem in the Python path (tens of milliseconds) and leaves the controller's
        counters, warm starts and the stack's clock as they were."""
        q = as_vector(q, self.robot.nq, "q")
        dq = as_vector(dq, self.nv, "dq")
        t = as_float(t, "t [s]")
        saved = (self.solves, self.cycles, self.fallbacks, self.stack._clock, dict(self._warm), self._solver_budget)
        self._infeasible_problem = None
        skip = self.skip_solve_when_feasible
        try:
            self.solver_budget = None
            self._skip_solve = False
            self._python_cycle(q, dq, t)
            problem = self._infeasible_problem
        finally:
            self.solves, self.cycles, self.fallbacks, self.stack._clock, self._warm, budget = saved
            self.solver_budget = budget
            self._skip_solve = skip
            self._infeasible_problem = None
        if problem is None:
            return ""
        rows = conflicting_set(problem)
        if not rows:
            return ""
        labels = problem.row_labels or tuple(f"row{k}" for k in range(problem.n_in))
        parts = [self._row_text(labels[k], side) for k, side in rows]
        return f"{len(rows)} constraint(s) cannot hold together (drop any one and the others can): " + "; ".join(parts)

    def _row_text(self, label: str, side: int) -> str:
        """A constraint row and one of its bounds, in words a user can act on."""
        bound = ">=" if side < 0 else "<="
        name, _, rest = label.partition("[")
        key = rest.rstrip("]")
        if name == "tau" and key in self.joint_names:
            j = self.joint_names.index(key)
            lim = float(self.tau_limit[j])
            return f"tau[{key}] {bound} {-lim if side < 0 else lim:+.4g} N m (its torque limit; torque_limit_scale)"
        if name == "ddq" and key in self.joint_names:
            return (
                f"ddq[{key}] {bound} its viable bound (the joint's position and velocity limits, as the acceleration "
                "that can still stop it: joint_deceleration, joint_limit_margin)"
            )
        for c in self.constraints:
            if name == c.name:
                k = int(key)
                value = float(c.lower[k] if side < 0 else c.upper[k])
                unit = "N m" if c.on == "tau" else "rad/s^2"
                return f"user constraint {label} {bound} {value:.4g} {unit} (on {c.on})"
        return f"{label} {bound}"

    @property
    def constraint_labels(self) -> tuple[str, ...]:
        """The QP's constraint rows: ``tau[j]`` (torque limits), ``ddq[j]`` (the joint's
        position and velocity limits as viable bounds on its acceleration), then the user
        constraints' rows ``name[k]``."""
        return self._labels(self.torque_limits, self.joint_bounds is not None)

    def describe(self) -> str:
        return (
            f"qp controller ({self.formulation}, solver {self.solver.name}), torque limits x{self.torque_limit_scale:g}"
        )

    @property
    def skip_solve_when_feasible(self) -> bool:
        """Whether a cycle whose unconstrained optimum meets every limit skips the solver
        (applies to both paths, compiled and Python)."""
        return self._skip_solve

    @skip_solve_when_feasible.setter
    def skip_solve_when_feasible(self, on: bool) -> None:
        self._skip_solve = bool(on)
        if self._cycle is not None:
            self._cycle.c.skip_solve_when_feasible = self._skip_solve

    def _prime(self) -> ControlResult:
        """The base's priming cycle, with the QP solved even where the unconstrained optimum is
        feasible (at rest at q0 it usually is): the solver's first solve is the costly one."""
        skip = self.skip_solve_when_feasible
        self.skip_solve_when_feasible = False
        try:
            return super()._prime()
        finally:
            self.skip_solve_when_feasible = skip

    def reset(self) -> None:
        super().reset()
        self.solver.reset()
        self.solves = 0
        self.cascades_stopped = self.cascades_rescued = 0
        self._warm.clear()
        self.cascade_solver.reset()
        if self._cycle is not None:
            self._cycle.c.reset()

    # ------------------------------------------------------------------ helpers
    def priority_factors(self, alpha: np.ndarray) -> np.ndarray:
        """Per-task weight factors from the hierarchy rank (continuous in alpha); cached
        while the priority matrix does not change."""
        key = alpha.tobytes()
        if key == self._factors_key:
            return self._factors
        r = hierarchy_rank(alpha)
        expo = np.clip((r - r.max()) / 2.0, -4.0, 0.0)
        # the least important task weighs 1: the solver's absolute tolerances then bound
        # every wrench's error, and the largest weight is at most ratio^4
        self._factors = self.priority_weight_ratio ** (expo - expo.min())
        self._factors_key = key
        return self._factors

    def _mass_model(self, inputs: CycleInputs) -> np.ndarray:
        """M~ = M + dt D (implicit damping) or M."""
        M = inputs.state.mass_matrix
        if self.implicit_damping:
            return M + self._dt_D
        return M.copy()

    def _joint_rows(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        if self.joint_bounds is None:
            return None
        return self.joint_bounds.acceleration_bounds(q, dq)

    def _labels(self, with_tau: bool, with_joint: bool) -> tuple[str, ...]:
        out: list[str] = []
        if with_tau:
            out += [f"tau[{j}]" for j in self.joint_names]
        if with_joint:
            out += [f"ddq[{j}]" for j in self.joint_names]
        for c in self.constraints:
            out += [f"{c.name}[{k}]" for k in range(c.E.shape[0])]
        return tuple(out)

    def _check_feasible(self, tau: np.ndarray, ddq: np.ndarray, bounds: tuple[np.ndarray, np.ndarray] | None) -> bool:
        if self.torque_limits and float(np.max(np.abs(tau) - self.tau_limit)) > 0.0:
            return False
        if bounds is not None and (float(np.max(bounds[0] - ddq)) > 0.0 or float(np.max(ddq - bounds[1])) > 0.0):
            return False
        for c in self.constraints:
            v = c.E @ (ddq if c.on == "ddq" else tau)
            if np.any(v < c.lower) or np.any(v > c.upper):
                return False
        return True

    def _fill_rows(
        self, C: np.ndarray, lo: np.ndarray, hi: np.ndarray, nvar: int, ns: int, bounds, tau_map, ddq_map
    ) -> None:
        """Constraint rows in the variables x (``nvar`` command variables, ``ns`` joint-bound
        slacks, then one slack per user constraint row): ``tau = tau_map[0] + tau_map[1] x``,
        ``ddq = ddq_map[0] + ddq_map[1] x``."""
        n = self.nv
        r = 0
        C.fill(0.0)
        if self.torque_limits:
            C[:n, :nvar] = tau_map[1]
            np.subtract(-self.tau_limit, tau_map[0], out=lo[:n])
            np.subtract(self.tau_limit, tau_map[0], out=hi[:n])
            r = n
        if bounds is not None:
            C[r : r + n, :nvar] = ddq_map[1]
            C[r : r + n, nvar : nvar + ns] = self._eye
            np.subtract(bounds[0], ddq_map[0], out=lo[r : r + n])
            np.subtract(bounds[1], ddq_map[0], out=hi[r : r + n])
            r += n
        su = nvar + ns  # the user rows' slacks, after the joint bounds'
        for c in self.constraints:
            c0, V = ddq_map if c.on == "ddq" else tau_map
            k = c.E.shape[0]
            C[r : r + k, :nvar] = c.E @ V
            C[r : r + k, su : su + k] = np.eye(k)
            su += k
            base = c.E @ c0
            lo[r : r + k] = c.lower - base
            hi[r : r + k] = c.upper - base
            r += k

    def _problem(self, nx: int, ns: int, with_bounds: bool, var_labels) -> QPProblem:
        """The controller's QP object, kept and refilled in place while its shape holds."""
        key = (nx, with_bounds)
        p = self._problems.get(key)
        if p is None:
            nc = (self.nv if self.torque_limits else 0) + (self.nv if with_bounds else 0)
            nc += sum(c.E.shape[0] for c in self.constraints)
            p = QPProblem(
                np.zeros((nx, nx)),
                np.zeros(nx),
                np.zeros((nc, nx)),
                np.zeros(nc),
                np.zeros(nc),
                row_labels=self._labels(self.torque_limits, with_bounds),
                var_labels=var_labels,
            )
            self._problems[key] = p
        return p

    def _solve(
        self,
        problem: QPProblem,
        x0: np.ndarray,
        *,
        key: Any = None,
        start: float | None = None,
        solver: QPSolver | None = None,
        guess_key: Any = None,
    ) -> tuple[np.ndarray | None, Any]:
        """Solve ``problem``: the previous active set of the problem named ``key`` first (kept
        if it is still optimal), else the solver, then polished to the exact optimum of its
        active set. ``start``: when the cycle's budget began (a cascade shares one budget);
        ``guess_key``: another problem (with the same rows) whose active set is tried when
        ``key`` has none yet."""
        self.last_problem = problem
        self.solves += 1
        now = time.perf_counter()
        if start is None:  # the cycle's budget runs from its start
            start = self._t_start if 0.0 < self._t_start <= now else now
        solver = self.solver if solver is None else solver
        # the previous cycle's active set, kept if it is still optimal (exactly: the KKT
        # conditions are checked): consecutive cycles rarely change it, and then no solver runs
        prev = self._warm.get(key)
        if prev is None and guess_key is not None:
            prev = self._warm.get(guess_key)
        if self.warm_active_set and prev is not None and prev.shape == (problem.n_in,):
            warm = active_set_solve(problem, prev)
            if warm is not None:
                x, self._warm[key], passes = warm
                if guess_key is not None:
                    self._warm[guess_key] = self._warm[key]
                sol = QPSolution(x, True, "solved (active set)", time.perf_counter() - now, passes)
                sol.extras["active_set"] = True
                return x, sol
        # a solver that certifies infeasibility gets the whole budget; another gets 3/4 of it,
        # the rest kept to tell an infeasible problem from a slow one if it fails
        budget = self.solver_budget
        deadline = None if budget is None else start + budget
        share = 1.0 if getattr(solver, "certifies_infeasibility", False) else 0.75
        sol = solver.solve(problem, x0, deadline=None if budget is None else start + share * budget)
        if sol.failure == "budget exceeded" and budget is not None:
            sol.reason = f"out of the cycle's time budget ({budget * 1e6:.3g} us) after {sol.iterations} steps"
        time_for_check = budget is None or time.perf_counter() < start + 0.5 * budget
        if sol.x is None and sol.failure != "infeasible" and time_for_check:
            infeasible, violation = elastic_check(problem, deadline=deadline)
            if infeasible:
                self._infeasible_problem = problem
                labels = problem.row_labels or tuple(f"row{k}" for k in range(problem.n_in))
                rows = [f"{labels[k]} (off by {violation[k]:+.3g})" for k in np.flatnonzero(violation)]
                sol.failure = "infeasible"
                sol.reason = "the constraints cannot all hold: " + ", ".join(rows)
            sol.extras["elastic_check"] = infeasible
        if sol.x is None and sol.failure == "infeasible":
            self._infeasible_problem = problem
        self._warm.pop(key, None)
        if sol.x is not None:
            # the exact optimum of the active set it found
            out = active_set_solve(problem, active_rows_of(problem, sol.x))
            sol.extras["polished"] = out is not None
            if out is not None:
                sol.x, self._warm[key] = out[0], out[1]
                if guess_key is not None:
                    self._warm[guess_key] = out[1]
        return sol.x, sol

    def _levels(self, A: np.ndarray) -> tuple[tuple[int, ...], ...]:
        key = A.tobytes()
        out = self._level_cache.get(key)
        if out is None:
            from ..priority import PriorityMatrix

            out = PriorityMatrix(self.stack.names, A).levels()
            if len(self._level_cache) > 64:
                self._level_cache.clear()
            self._level_cache[key] = out
        return out

    def _cascade(
        self,
        p: QPProblem,
        x0: np.ndarray,
        blocks: Sequence[slice],
        ns: int,
        levels: tuple[tuple[int, ...], ...],
        key: bytes,
        start: float | None,
    ) -> tuple[np.ndarray | None, Any]:
        """One lexicographic cascade for one ordering (``levels``, top first).

        Level ``k`` minimises the cost of its own tasks (their blocks of ``p``'s block-diagonal
        objective, the weighted mode's factors inside the level) over every variable not yet
        fixed, subject to all of ``p``'s constraints, with the levels above fixed at their
        optimum; the levels below are free (weight ``LEXICOGRAPHIC_LOWER_WEIGHT``, which only
        makes the level's problem strictly convex) and the joint-bound slacks keep their
        weight relative to the level's. A level's own variables are then fixed: their
        optimum is unique (each task's block is positive definite)."""
        nx = p.nx
        m = nx - ns
        start = time.perf_counter() if start is None else start
        x = np.array(x0, dtype=float)
        fixed = np.zeros(nx, dtype=bool)
        fixed[m:] = True  # the slacks are not a level's: each level gets its own (below)
        slack = np.arange(m, nx)
        last = None
        prev: tuple[np.ndarray, np.ndarray] | None = None  # the help the level above asked of those below
        for depth, level in enumerate(levels):
            own = np.zeros(nx, dtype=bool)
            for i in level:
                own[blocks[i]] = True
            low = ~fixed & ~own
            io = np.flatnonzero(own)
            Ho = p.H[np.ix_(io, io)]
            Co = p.C[:, io]
            # what the levels below can do, as the range of their columns: C_low x_low = U y
            # (U orthonormal, y in the rows' units), with a cost that only makes the level's
            # problem strictly convex: a unit of y costs LEXICOGRAPHIC_LOWER_WEIGHT times what
            # the same effect on the rows costs through the level's own variables
            U = np.zeros((p.n_in, 0))
            if low.any() and p.n_in:
                Uf, sv, _ = np.linalg.svd(p.C[:, low], full_matrices=False)
                U = Uf[:, sv > 1e-9 * sv[0]] if sv.size and sv[0] > 0.0 else U
            r = U.shape[1]
            col2 = float(np.max(np.einsum("ij,ij->j", Co, Co), initial=0.0))
            hmax = float(np.max(np.diagonal(Ho), initial=1.0))
            eps = self.lexicographic_regularisation * hmax / max(col2, 1e-300)
            nsub = io.size + r + ns
            H = np.zeros((nsub, nsub))
            H[: io.size, : io.size] = Ho
            H[io.size : io.size + r, io.size : io.size + r] = eps * np.eye(r)
            if ns:
                H[io.size + r :, io.size + r :] = np.eye(ns) * (self.slack_weight * hmax)
            gsub = np.zeros(nsub)
            gsub[: io.size] = p.g[io]
            Csub = np.hstack([Co, U, p.C[:, slack]])
            done = fixed.copy()
            done[m:] = False
            shift = p.C[:, done] @ x[done] if done.any() else 0.0
            lo, hi = p.l - shift, p.u - shift
            if depth:
                # the levels above left some rows exactly at their bound: a rounding error
                # must not make this level's problem infeasible (the torque is clipped to
                # its limits at the end)
                lo = lo - 1e-9 * (1.0 + np.abs(p.l))
                hi = hi + 1e-9 * (1.0 + np.abs(p.u))
            sub = QPProblem(
                H,
                gsub,
                Csub,
                lo,
                hi,
                row_labels=p.row_labels,
                var_labels=tuple(p.var_labels[k] for k in io)
                + tuple(f"lower[{k}]" for k in range(r))
                + tuple(p.var_labels[k] for k in slack)
                if p.var_labels
                else (),
            )
            guess = np.concatenate([x[io], np.zeros(r), x[slack]])
            lkey = (key, depth)
            solver = self.cascade_solver
            # a new ordering (a transition begins) starts from the active set of the same
            # level in the ordering solved last
            xs, last = self._solve(sub, guess, key=lkey, start=start, solver=solver, guess_key=("level", depth))
            if xs is None:
                names = ", ".join(self.stack.names[i] for i in level)
                why = f"level {depth + 1} of {len(levels)} ({names}): {last.reason or last.status}"
                if prev is None:
                    last.reason = why
                    return None, last
                # a lower level failed (a rounding error where the levels above left no room):
                # the level above's answer stands, its help from below realised by least squares
                self.cascades_rescued += 1
                cols, help_ = prev
                x[cols] = np.linalg.lstsq(p.C[:, cols], help_, rcond=None)[0]
                out = QPSolution(x, True, "solved (lexicographic, stopped)", last.solve_time, last.iterations)
                out.reason = why
                return x, out
            x[io] = xs[: io.size]
            x[slack] = xs[io.size + r :]
            prev = (np.flatnonzero(low), U @ xs[io.size : io.size + r]) if r else None
            fixed |= own
            budget = self.solver_budget
            if depth + 1 < len(levels) and budget is not None and time.perf_counter() > start + budget:
                # out of the cycle's budget: the cycle fails like any solve out of its budget
                # (the safe torque: the last valid one, flagged). Keeping the levels solved
                # and realising the rest by least squares was tried: it meets the limits but
                # jumped by up to 48 N m against the next full cascade
                self.cascades_stopped += 1
                out = QPSolution(None, False, "budget exceeded", last.solve_time, last.iterations)
                out.failure = "budget exceeded"
                out.reason = (
                    f"out of the cycle's time budget ({budget * 1e3:g} ms) after level {depth + 1} of {len(levels)}"
                )
                return None, out
        return x, last

    def _fail(self, sol: Any, commands: list[np.ndarray], inputs: CycleInputs) -> ControlResult:
        who = self.solver.name if self.priority_mode == "weighted" else f"lexicographic ({self.cascade_solver.name})"
        message = f"{who}: {sol.reason or sol.status}"
        why = self.gravity_diagnosis(inputs.state.gravity)
        if why:
            message += f"; {why}"
        return ControlResult(
            gravity_exceeds=self.gravity_exceeds(inputs.state.gravity),
            tau=np.zeros(self.nv),  # the safe torque is set by Controller._finish
            status=f"qp failed ({sol.failure or sol.status})",
            fallback=True,
            solve_time=sol.solve_time,
            iterations=sol.iterations,
            message=message,
            task_commands=commands,
        )

    def _var_labels(self, command_vars: tuple[str, ...], with_bounds: bool) -> tuple[str, ...]:
        return command_vars + (self._slack_names if with_bounds else ()) + self._user_slack_names

    def _solve_rows(
        self, p: QPProblem, x0: np.ndarray, nvar: int
    ) -> tuple[np.ndarray | None, Any, tuple[str, ...] | None]:
        """Solve ``p`` (``nvar`` command variables, then the slacks of the joint bounds and
        the user rows) with every row held exactly, the slacks' columns left out: the usual
        case. Only when those rows cannot all hold (certified infeasible, or no solution from
        a solver that does not certify) the slacks take the least they must. ``(x, solution,
        conflict)``: conflict None when held exactly, else the rows the certificate named."""
        if p.nx == nvar:
            x, sol = self._solve(p, x0)
            return x, sol, None
        hard = QPProblem(
            np.ascontiguousarray(p.H[:nvar, :nvar]), p.g[:nvar], np.ascontiguousarray(p.C[:, :nvar]), p.l, p.u,
            row_labels=p.row_labels, var_labels=p.var_labels[:nvar],
        )  # fmt: skip
        x, sol = self._solve(hard, x0[:nvar], key="hard")
        self.last_problem = p  # the cycle's QP (the hard one is its restriction)
        if x is not None:
            full = np.zeros(p.nx)
            full[:nvar] = x
            return full, sol, None
        certifies = getattr(self.solver, "certifies_infeasibility", False)
        if sol.failure == "infeasible" or (not certifies and sol.failure == "max iterations"):
            labels = p.row_labels or tuple(f"row{k}" for k in range(p.n_in))
            conflict = tuple(labels[k] for k in sol.extras.get("conflict", ()))
            self._infeasible_problem = hard  # its rows cannot all hold: explain_infeasible names them
            x, sol = self._solve(p, x0, key="soft")
            self._infeasible_problem = hard
            if x is not None:
                return x, sol, conflict
        return None, sol, None

    def _solved_status(
        self, x: np.ndarray, nvar: int, ns: int, bounds: Any, g: np.ndarray, p: QPProblem, conflict: Any
    ) -> tuple[str, str]:
        """A solved QP's status and message: ``"ok"``, or ``"limited"`` when the rows could
        not all hold (``conflict``: the rows its certificate named; None when they held): every
        hard limit (the torques) held, and the joint bounds and user constraints that no torque
        within the limits could meet were relaxed as little as the slacks' weights allow (the
        message names each, and gravity ``g`` [N m] beyond a torque limit if it is). Gravity
        beyond a torque limit alone also makes a cycle ``"limited"``."""
        why = self.gravity_diagnosis(g)
        if conflict is None:
            if not why:
                return "ok", ""
            return "limited", why + "; the closest feasible torque was sent"
        parts = []
        if ns and bounds is not None:
            sj = x[nvar : nvar + ns]
            b = np.where(sj > 0.0, bounds[0], bounds[1])
            for j in np.flatnonzero(np.abs(sj) > 1e-6 * (1.0 + np.abs(b))):
                parts.append(
                    f"ddq[{self.joint_names[j]}] {'>=' if sj[j] > 0 else '<='} {b[j]:.4g} rad/s^2 missed by "
                    f"{abs(sj[j]):.3g}"
                )
        k0 = nvar + ns
        for c in self.constraints:
            k = c.E.shape[0]
            su = x[k0 : k0 + k]
            b = np.where(su > 0.0, c.lower, c.upper)
            unit = "rad/s^2" if c.on == "ddq" else "N m"
            for i in np.flatnonzero(np.abs(su) > 1e-6 * (1.0 + np.abs(b))):
                parts.append(
                    f"{c.name}[{i}] {'>=' if su[i] > 0 else '<='} {b[i]:.4g} {unit} missed by {abs(su[i]):.3g}"
                )
            k0 += k
        message = (
            f"the joint bounds and constraints cannot all hold with the torque available ({', '.join(conflict)}): "
            + (", ".join(parts) if parts else "each missed by less than 1e-6 of its bound")
            + "; the closest feasible torque was sent"
        )
        return "limited", message + (f"; {why}" if why else "")

    def gravity_exceeds(self, g: np.ndarray) -> tuple[tuple[str, float, float], ...]:
        """``(joint, |g_j| [N m], limit [N m])`` for every joint whose gravity torque ``g``
        exceeds its torque limit."""
        if not self.torque_limits:
            return ()
        over = np.flatnonzero(np.abs(g) > self.tau_limit)
        return tuple((self.joint_names[j], float(abs(g[j])), float(self.tau_limit[j])) for j in over)

    def gravity_diagnosis(self, g: np.ndarray) -> str:
        """Why the torque limits cannot hold the robot at a configuration, when gravity
        alone asks more than a joint's limit (``g`` [N m]: the gravity torque there); ''
        otherwise."""
        if not self.torque_limits:
            return ""
        over = np.flatnonzero(np.abs(g) > self.tau_limit)
        if over.size == 0:
            return ""
        parts = [f"{abs(g[j]):.3g} N m at {self.joint_names[j]} (limit {self.tau_limit[j]:.3g} N m)" for j in over]
        return "gravity alone needs " + ", ".join(parts) + ": the torque limits cannot hold the robot here"

    def _finish_tau(self, tau: np.ndarray) -> np.ndarray:
        if self.torque_limits:
            # the solver meets the limits to its tolerance; remove that residue exactly
            np.clip(tau, -self.tau_limit, self.tau_limit, out=tau)
        return tau

    # ------------------------------------------------------------------ backends
    def _command(self, inputs: CycleInputs) -> ControlResult:
        run = self._command_wrench if self.formulation == "wrench" else self._command_dynamics
        if self.priority_mode == "weighted":
            return run(inputs)
        start = time.perf_counter()
        vertices = self.stack.schedule.vertices_at(inputs.t)
        if len(vertices) == 1:  # a hold: one cascade, on this cycle's own projectors
            A = vertices[0][1]
            return run(inputs, self._levels(A), A.tobytes(), start)
        # a transition under way: each end's strict controller, on its own projectors,
        # blended with the eq. 7 weights (see the class's documentation)
        parts = []
        for weight, A in vertices:
            P = self.projector.compute_unchecked(inputs.jacobian, A)
            res = run(replace(inputs, alpha=A, projectors=P), self._levels(A), A.tobytes(), start)
            if res.fallback:
                return res
            parts.append((weight, res))
        return self._blend(parts)

    def _blend(self, parts: list[tuple[float, ControlResult]]) -> ControlResult:
        """The convex combination of several strict controllers' results (the torque, the
        predicted acceleration, the task commands and what the limits moved)."""
        nt = len(self.stack)
        tau = np.zeros(self.nv)
        ddq = np.zeros(self.nv)
        commands = [np.zeros(t.dim) for t in self.stack.tasks]
        accs = [np.zeros(self.nv) for _ in range(nt)]
        active: list[str] = []
        solved: list[ControlResult] = []
        for w, r in parts:
            tau += w * r.tau
            assert r.ddq is not None
            ddq += w * r.ddq
            for i, c in enumerate(r.task_commands):
                commands[i] += w * c
            for i, a in enumerate(r.task_accelerations or ()):
                accs[i] += w * a
            active += [a for a in r.active if a not in active]
            if r.status != "unconstrained":
                solved.append(r)
        res = ControlResult(
            tau,
            status="ok" if solved else "unconstrained",
            solve_time=sum(r.solve_time for _, r in parts),
            iterations=sum(r.iterations for _, r in parts),
            active=tuple(active),
            task_commands=commands,
            ddq=ddq,
        )
        src = solved[0]._dev_src if solved else None
        if src is None:
            res._dev_src = ("0", self._rows)
        elif self.formulation == "wrench":
            res._dev_src = ("w", self._rows, np.concatenate(commands), src[3])
        else:
            res.task_accelerations = accs
            res._dev_src = ("y", self._rows, np.concatenate(accs), src[3], src[4], src[5])
        if self.formulation == "dynamics" and src is None:
            res.task_accelerations = accs
        return res

    def _command_wrench(
        self, inputs: CycleInputs, levels: Any = None, key: bytes = b"", start: float | None = None
    ) -> ControlResult:
        st, P, terms = inputs.state, inputs.projectors, inputs.terms
        tasks = self.stack.tasks
        rows = self._rows
        m = self.stack.dim
        w_star = np.empty(m)
        G = np.empty((self.nv, m))
        for i, (task, tt) in enumerate(zip(tasks, terms)):
            w_star[rows[i]] = task.wrench(tt)
            np.matmul(P[i], tt.jacobian.T, out=G[:, rows[i]])
        g = st.gravity
        tau0 = g + G @ w_star
        Minv = np.linalg.inv(self._mass_model(inputs))  # 7 x 7, symmetric positive definite
        bias = st.nonlinear_effects + self.damping * st.dq
        ddq0 = Minv @ (tau0 - bias)
        bounds = self._joint_rows(st.q, st.dq)
        commands = [w_star[r] for r in rows]
        if self.skip_solve_when_feasible and self._check_feasible(tau0, ddq0, bounds):
            res = ControlResult(tau0, status="unconstrained", task_commands=commands, ddq=ddq0)
            res._dev_src = ("0", rows)
            return res

        K = Minv @ G  # ddq(w) = a_free + K w
        a_free = ddq0 - K @ w_star
        factors = self.priority_factors(inputs.alpha)
        ns = self.nv if bounds is not None else 0
        nsl = ns + self._nu  # every slack: the joint bounds', the user rows'
        nx = m + nsl
        p = self._problem(nx, nsl, bounds is not None, self._var_labels(self._wrench_vars, bounds is not None))
        H = p.H
        H.fill(0.0)
        for i, task in enumerate(tasks):
            r = rows[i]
            H[r, r] = factors[i] * self._wrench_metric(task, G[:, r], K[:, r], terms[i].jacobian, Minv)
        if nsl:
            wmax = float(np.max(np.diagonal(H)[:m]))
            H[m:, m:] = np.eye(nsl) * (self.slack_weight * wmax)
        p.g[:m] = -(H[:m, :m] @ w_star)
        p.g[m:] = 0.0
        self._fill_rows(p.C, p.l, p.u, m, ns, bounds, (g, G), (a_free, K))
        x0 = np.zeros(nx)
        x0[:m] = w_star
        conflict = None
        if levels is None:
            x, solution, conflict = self._solve_rows(p, x0, m)
        else:
            x, solution = self._cascade(p, x0, rows, nsl, levels, key, start)
        if x is None:
            return self._fail(solution, commands, inputs)
        w = x[:m]
        tau = self._finish_tau(g + G @ w)
        status, message = self._solved_status(x, m, ns, bounds, st.gravity, p, conflict)
        res = ControlResult(
            tau,
            status=status,
            message=message,
            gravity_exceeds=self.gravity_exceeds(st.gravity) if status == "limited" else (),
            solve_time=solution.solve_time,
            iterations=solution.iterations,
            active=p.active_rows(x),
            task_commands=[w[r].copy() for r in rows],
            ddq=a_free + K @ w,
        )
        res._dev_src = ("w", rows, w.copy(), w_star)
        return res

    def _wrench_metric(
        self, task: Any, G_i: np.ndarray, K_i: np.ndarray, J_i: np.ndarray, Minv: np.ndarray
    ) -> np.ndarray:
        """W_i of the wrench formulation (before the priority factor).

        ``"acceleration"`` (default): the deviation is measured by the change of joint
        acceleration it causes, in the kinetic-energy metric (Gauss's principle of least
        constraint): ``dtau^T M~^-1 dtau = dw^T (G_i^T M~^-1 G_i) dw``; a light joint is
        therefore never used to absorb torque. ``"torque"``: by the torque it changes,
        ``G_i^T G_i``. Both get ``wrench_regularisation`` times the mean eigenvalue of the
        same metric without the projector (``J_i M~^-1 J_i^T``, or ``J_i J_i^T``) added,
        so that wrench components without effect (all of them for a removed task) stay
        at ``w_i*`` and the Hessian stays well conditioned; then the task weight.
        ``"wrench"``: the task weight alone (task units).
        """
        Wu = task.weight.matrix
        if self.wrench_metric == "wrench":
            return Wu
        if self.wrench_metric == "acceleration":
            T = G_i.T @ K_i
            ref_trace = float(np.einsum("ij,jk,ik->", J_i, Minv, J_i))
        else:
            T = G_i.T @ G_i
            ref_trace = float(np.einsum("ij,ij->", J_i, J_i))
        T = 0.5 * (T + T.T)
        scale = max(ref_trace / task.dim, 1e-12)
        T[np.diag_indices(task.dim)] += self.wrench_regularisation * scale
        if task.weight.is_scalar:
            return task.weight.value * T if task.weight.value != 1.0 else T
        L = np.linalg.cholesky(Wu)
        return L @ T @ L.T

    def _task_hessians(self, inputs: CycleInputs, factors: np.ndarray):
        """Per task: (H_i, f_i) of ||J y + dJdq - a*||^2_W + eps ||N y||^2 (+ lambda^2 ||y||^2)."""
        out = []
        commands = []
        N = self.projector.block_nullspaces(inputs.jacobian)
        if self.singularity_band > 0.0:
            S, V = self.projector.block_svd(inputs.jacobian)
        for i, (task, tt) in enumerate(zip(self.stack.tasks, inputs.terms)):
            a_star = task.acceleration(tt)
            commands.append(a_star)
            b = a_star if tt.drift is None else a_star - tt.drift
            J = tt.jacobian
            W = task.weight
            JW = J.T * (factors[i] * W.value) if W.is_scalar else J.T @ (factors[i] * W.matrix)
            Hi = JW @ J
            # the regulariser is relative to the task's own curvature (its trace per row):
            # it only acts in the null space of J_i, so it biases nothing when no
            # constraint is active, and it keeps the Hessian's conditioning ~1/epsilon
            scale = max(float(np.trace(Hi)) / task.dim, 1e-12)
            Hi += (self.nullspace_regularisation * scale) * N[i]
            if self.singularity_band > 0.0:
                # selectively damped least squares: a direction whose singular value s is
                # below eps = band * s_max gets lambda^2 = eps^2 - s^2, so that its gain
                # s / (s^2 + lambda^2) = s / eps^2 falls to 0 with s instead of blowing up
                # as 1/s (continuous at s = eps; exact J^+ when every s >= eps)
                sl = self._rows[i]
                s_b, V_b = S[sl], V[sl]
                eps = self.singularity_band * float(np.max(s_b)) if s_b.size else 0.0
                near = (s_b > 0.0) & (s_b < eps)
                if np.any(near):
                    w_i = factors[i] * (W.value if W.is_scalar else float(np.trace(W.matrix)) / task.dim)
                    lam2 = (eps * eps - s_b[near] ** 2) * w_i
                    Vn = V_b[near]
                    Hi += (Vn.T * lam2) @ Vn
            if self.task_damping:
                Hi[np.diag_indices(self.nv)] += self.task_damping
            out.append((Hi, -(JW @ b)))
        return out, commands

    def _command_dynamics(
        self, inputs: CycleInputs, levels: Any = None, key: bytes = b"", start: float | None = None
    ) -> ControlResult:
        st, P = inputs.state, inputs.projectors
        n = self.nv
        nt = len(self.stack)
        factors = self.priority_factors(inputs.alpha)
        blocks, commands = self._task_hessians(inputs, factors)
        y0 = np.concatenate([np.linalg.solve(Hi, -fi) for Hi, fi in blocks])
        S = P.transpose(1, 0, 2).reshape(n, nt * n)  # [P_1 ... P_nt]: ddq = S y
        Mt = self._mass_model(inputs)
        bias = st.nonlinear_effects + self.damping * st.dq  # tau = Mt ddq + bias
        ddq0 = S @ y0
        tau0 = Mt @ ddq0 + bias
        bounds = self._joint_rows(st.q, st.dq)
        if self.skip_solve_when_feasible and self._check_feasible(tau0, ddq0, bounds):
            res = ControlResult(
                tau0,
                status="unconstrained",
                task_commands=commands,
                ddq=ddq0,
                task_accelerations=[y0[i * n : (i + 1) * n] for i in range(nt)],
            )
            res._dev_src = ("0", self._rows)
            return res
        ny = nt * n
        ns = n if bounds is not None else 0
        nsl = ns + self._nu
        nx = ny + nsl
        p = self._problem(nx, nsl, bounds is not None, self._var_labels(self._dynamics_vars, bounds is not None))
        H, gvec = p.H, p.g
        H.fill(0.0)
        gvec.fill(0.0)
        for i, (Hi, fi) in enumerate(blocks):
            sl = slice(i * n, (i + 1) * n)
            H[sl, sl] = Hi
            gvec[sl] = fi
        if nsl:
            hmax = float(np.max(np.diagonal(H)[:ny]))
            H[ny:, ny:] = np.eye(nsl) * (self.slack_weight * hmax)
        self._fill_rows(p.C, p.l, p.u, ny, ns, bounds, (bias, Mt @ S), (self._zero_n, S))
        x0 = np.zeros(nx)
        x0[:ny] = y0
        conflict = None
        if levels is None:
            x, solution, conflict = self._solve_rows(p, x0, ny)
        else:
            blocks = [slice(i * n, (i + 1) * n) for i in range(nt)]
            x, solution = self._cascade(p, x0, blocks, nsl, levels, key, start)
        if x is None:
            return self._fail(solution, commands, inputs)
        ddq = S @ x[:ny]
        tau = self._finish_tau(Mt @ ddq + bias)
        status, message = self._solved_status(x, ny, ns, bounds, st.gravity, p, conflict)
        res = ControlResult(
            tau,
            status=status,
            message=message,
            gravity_exceeds=self.gravity_exceeds(st.gravity) if status == "limited" else (),
            solve_time=solution.solve_time,
            iterations=solution.iterations,
            active=p.active_rows(x),
            task_commands=commands,
            ddq=ddq,
            task_accelerations=[x[i * n : (i + 1) * n].copy() for i in range(nt)],
        )
        res._dev_src = ("y", self._rows, x[:ny].copy(), y0, inputs.jacobian.copy(), n)
        return res
