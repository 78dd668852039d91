r"""Whole-body control of a floating-base robot with contacts: the generalized projector
inside a QP with the robot's dynamics, contact forces, friction, torque and joint limits.

The robot: configuration ``q`` (base pose and ``n`` joints), velocity ``v`` (``6 + n``),
actuation :math:`S = [0\;I]` (no torque on the base). The floor pushes on each engaged
contact ``c`` with point forces :math:`f_c` (world axes) at its corners, generalized force
:math:`J_c^T G_c f_c` (:mod:`gproj_qp.contacts`). The equation of motion

.. math::  \tilde M \ddot q + h + D v = S^T \tau + \sum_c J_c^T G_c f_c

(:math:`\tilde M = M + T D`, the plant's joint damping ``D`` integrated implicitly over
the control period ``T``, as on the arm) splits into its six base rows, which the task
and contact forces must balance (they are the QP's equalities), and its ``n`` actuated
rows, which give the torque.

**How the projector enters, with contacts.** Every engaged contact is a block of rows in
the stacked Jacobian (6 for a sole, 3 for a foot point) and every task yields to it with
:math:`\alpha_{i,c} = s_c` (its activation): the generalized projector :math:`P_i` of a
task removes the directions of the contacts it yields to, as it removes those of the
tasks above it. The joint acceleration is

.. math::  \ddot q = a_0 + \sum_i B_i y_i

(:math:`a_0` the contacts' drift compensation: :math:`J_c a_0 = -\dot J_c v` for the engaged
contacts, a contact being switched weighted by :math:`s_c / (1 - s_c)` so that :math:`a_0`
is continuous in :math:`s_c`) with one variable block :math:`y_i` per task (``m_i`` values) and

* ``dynamics``: :math:`B_i = P_i J_i^T`, :math:`\ddot q_i = J_i^T y_i` (GHC with the
  per-task accelerations restricted to each task's row space: as many variables as task
  rows); each task is judged on its own projected contribution, cost
  :math:`\sum_i w_i \|J_i P_i J_i^T y_i + \dot J_i v + J_i a_0 - a_i^*\|^2` (with contacts in
  the projector even the top task's :math:`P_i` is not :math:`I`), plus a selective damping
  of each task's weak directions (``singularity_band``, as on the arm) and a floor on the
  QP's own scale (``regularisation``);
* ``wrench``: :math:`y_i = w_i` the task wrench of eq. 5 (GHCJT-like; the contact forces
  are not projected), cost :math:`\sum_i w_i \|w_i - w_i^*\|^2` in the metric of the
  kinetic energy of the task's acceleration :math:`B_i^T \tilde M B_i`. By default
  (``wrench_projector="dynamic"``) the generalized projector is computed in the metric of
  the contact-constrained inverse inertia :math:`N` (:math:`L L^T = N`, :math:`\hat J_i =
  J_i L`, :math:`B_i = L \hat P_i \hat J_i^T`, the drift compensation :math:`a_0` of the
  held contacts): a task's wrench, whatever the QP makes of it, does not accelerate the
  tasks it yields to, and the held contacts need no rows. The joint-space projector of
  eq. 5 (``"kinematic"``: :math:`B_i = \tilde M^{-1} P_i J_i^T`, the contacts held by
  consistency wrenches :math:`\lambda`) lets a lower task's wrench push the tasks above
  through the robot's inertia: on the arm a disturbance the paper accepts, on one foot a
  fall (measured: README).

Contact forces are variables, never projected. The contacts' kinematic constraints
:math:`J_c \ddot q + \dot J_c v = 0` hold while ``s_c > 0`` (a contact being released within
``release_acceleration`` :math:`(1 - s_c) / s_c`: free as :math:`s_c \to 0`); where every task yields fully
to a contact (``dynamics``, ``s_c = 1``) they hold by construction (:math:`J_c P_i = 0`,
:math:`J_c a_0 = -\dot J_c v`) and are not repeated. Tasks are weighted by their place in
the hierarchy (``priority_weight_ratio`` per strict level), as on the arm.

Constraints: the six base rows (equalities); the torque limits; the joints' viable
acceleration bounds (position and velocity limits); per contact point
:math:`f_z \ge 0` and the friction pyramid inscribed in the cone; per contact
:math:`\sum f_z \le s_c F_c` with :math:`F_c = f_{max}`, or while a release runs, the
contact's load when it started (so the load leaves the foot along the eq. 7 profile).
Forces are regularised by :math:`\rho_f (1 + \kappa (1 - s_c)) \|f_c\|^2 / m^2`
(``force_regularisation`` :math:`\rho_f`, ``release_weight`` :math:`\kappa`): a unique
distribution, pulled to zero as a contact is released.

The QP is solved at every cycle (the force distribution is always its job), under the
cycle's solver budget; a failed cycle repeats the last valid torque, flagged (a floating
base has no safe gravity compensation).
"""

from __future__ import annotations

import copy
import itertools
import logging
import math
import time
from typing import Any

import numpy as np

from ..errors import InputError
from ..projector import StackProjector, hierarchy_rank
from ..validation import as_float, as_vector
from .base import Controller, ControlResult, CycleInputs
from .joint_limits import JointLimitBounds
from .mass_estimate import MassEstimate
from .qp_controller import _DEFAULT_BUDGET, DEFAULT_SOLVER_BUDGET, REFERENCE_SOLVER_BUDGET
from .qp_problem import QPProblem, active_labels_of, polish
from .solvers import DualActiveSetSolver, ProxQPSolver, QPSolver, default_solver, make_solver

_SOLVER_FAILED = -4  # gproj_qp._core.SOLVER_FAILED

__all__ = ["WholeBodyController"]

logger = logging.getLogger(__name__)

FORMULATIONS = ("dynamics", "wrench")
CONTACT_SWITCHING = ("blend", "interpolate")
_INF = 1e20  # a bound ProxQP treats as none


class WholeBodyController(Controller):
    """The QP backend for a floating-base robot (see the module). ``make_controller("qp",
    robot, stack)`` builds it when the robot has a floating base.

    Args:
        robot, stack: a floating-base robot; its stack holds tasks and contacts.
        formulation: ``"dynamics"`` (default) or ``"wrench"``.
        solver: a solver name (:func:`~gproj_qp.controllers.solvers.make_solver`).
        torque_limits, position_limits, velocity_limits: switch each constraint.
        joint_deceleration: deceleration [rad/s^2] kept to stop a joint before its limit
            (scalar or per joint; default 10).
        joint_limit_margin: distance [rad] kept from the position limits.
        priority_weight_ratio: weight ratio between consecutive strict levels.
        singularity_band, regularisation: the ``dynamics`` task damping (below the band,
            relative) and the floor on every direction of the tasks' variables (relative to the
            top task's curvature: the QP's condition number stays below its inverse).
        wrench_regularisation: the ``wrench`` formulation's relative regularisation.
        force_regularisation: :math:`\\rho_f` (relative to the accelerations' scale).
        release_weight: :math:`\\kappa`, the extra force weight of a contact at ``s = 0``.
        mass_estimate: how the plant's mass over the model's is estimated on line, the
            model's inertia and gravity scaled by it (:mod:`~gproj_qp.controllers.mass_estimate`):
            ``"joints"`` (default: from the joints that hold no engaged contact, no sensor
            needed), ``"loads"`` (from the contacts' measured normal loads, passed by
            :meth:`observe_loads`: foot force sensors) or ``"off"``.
        mass_estimate_time_constant: [s] of the estimate's low-pass filter.
        slack_weight: where the rows cannot all hold (certified infeasible), each joint
            bound gets a slack of this weight times the QP's largest diagonal entry, the
            other rows held as before: the cycle is ``"limited"``, the message names the
            bounds missed (as the arm's QP does).
        release_acceleration: :math:`a_r` [m/s^2, rad/s^2]: the acceleration of a contact
            being released stays within :math:`a_r (1 - s) / s` of zero (held at ``s = 1``,
            free at ``s = 0``); one being engaged is held from its first cycle.
        contact_switching: how a contact being switched (``0 < s < 1``) enters the cycle:
            ``"blend"`` (default): the QP is solved at both ends of each running switch
            (the contact engaged, ``s = 1``, and released, ``s = 0``; ``2^k`` ends for ``k``
            switches at once), each on its own projectors, and the torques, forces and
            accelerations are blended with the weights ``s`` and ``1 - s``: the command
            is linear in ``s``, so eq. 7's profile sets its rate; ``"interpolate"``: one QP
            at the interpolated ``s`` (the load bound, force regularisation, projector
            entries and release slack above), whose optimum moves almost entirely while
            ``1 - s < 0.01``, so that most of the switch happens in its first cycles
            (measured: README).
        wrench_projector: the ``wrench`` formulation's projectors: ``"dynamic"`` (default
            with ``contact_switching="blend"``): the generalized projector in the metric of
            the contact-constrained inverse inertia (a task's wrench, whatever the QP makes
            of it, does not accelerate the tasks above it, and the contacts hold by
            construction; see :meth:`_dynamic_task_part`); ``"kinematic"`` (the only one
            with ``"interpolate"``, whose fractional activations have no constrained
            inertia): the joint-space projector of paper eq. 5, the contacts held by the
            consistency wrenches :math:`\\lambda`; lower tasks' wrenches then push the
            higher tasks through the robot's inertia (measured on ``g1-foot-switch``: the
            robot falls at the end of its weight shift).
        implicit_damping: model the plant's implicit joint damping (``M + T D``).
        solver_eps, solver_max_iter, solver_budget: as for the arm's QP (the budget: 0.5 ms
            where the compiled cycle runs, 5 ms on the Python path).
    """

    backend = "qp"
    needs_dynamics = True
    _loads_out: np.ndarray | None = None  # a compiled cycle's results, its loads read from them when asked
    _check_loads: bool = True  # the next compiled cycle updates the load memory whatever the core saw

    def __init__(
        self,
        robot: Any,
        stack: Any,
        *,
        formulation: str = "dynamics",
        solver: str | QPSolver | None = None,
        torque_limits: bool = True,
        position_limits: bool = True,
        velocity_limits: bool = True,
        joint_deceleration: Any = 10.0,
        joint_limit_margin: float = 0.0,
        priority_weight_ratio: float = 10.0,
        singularity_band: float = 0.1,
        regularisation: float = 1e-8,
        wrench_regularisation: float = 1e-3,
        force_regularisation: float = 1e-2,
        release_weight: float = 10.0,
        release_acceleration: float = 1.0,
        contact_switching: str = "blend",
        slack_weight: float = 1e6,
        mass_estimate: str = "joints",
        mass_estimate_time_constant: float = 0.1,
        wrench_projector: str | None = None,
        implicit_damping: bool = True,
        solver_eps: float = 1e-9,
        solver_max_iter: int = 200,
        solver_budget: Any = _DEFAULT_BUDGET,
        **kwargs: Any,
    ) -> None:
        if not getattr(robot, "floating", False):
            raise InputError("WholeBodyController needs a floating-base robot; an arm uses QPController")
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
        if (
            isinstance(solver_max_iter, bool)
            or not isinstance(solver_max_iter, (int, np.integer))
            or solver_max_iter < 1
        ):
            raise InputError(f"solver_max_iter must be a positive integer, got {solver_max_iter!r}")
        eps = as_float(solver_eps, "solver_eps", low=0.0, low_open=True)
        if solver is None:
            solver = default_solver()
        if isinstance(solver, QPSolver):
            self.solver = solver
        elif solver == "proxqp":
            # a warm solve that has not converged in 15 outer iterations (closed-loop solves
            # take <= 10) is started again cold, which converges in ~15 on this QP: at a
            # contact switch the previous cycle's multipliers are a poor start
            self.solver = ProxQPSolver(eps=eps, max_iter=int(solver_max_iter), warm_max_iter=15)
        else:
            self.solver = make_solver(solver, eps=eps, max_iter=int(solver_max_iter))
        default_budget = solver_budget is _DEFAULT_BUDGET
        self.solver_budget = DEFAULT_SOLVER_BUDGET if default_budget else solver_budget
        self.torque_limits = bool(torque_limits)
        n = robot.n_joints
        self.n_act = n
        self.joint_bounds: JointLimitBounds | None = None
        if position_limits or velocity_limits:
            a_max = as_vector(joint_deceleration, n, "joint_deceleration [rad/s^2]", allow_scalar=True)
            self.joint_bounds = JointLimitBounds(
                robot.q_min, robot.q_max, robot.v_max, a_max, self.control_dt,
                margin=as_float(joint_limit_margin, "joint_limit_margin [rad]", low=0.0),
                position=position_limits, velocity=velocity_limits,
            )  # fmt: skip
        self.priority_weight_ratio = as_float(priority_weight_ratio, "priority_weight_ratio", low=1.0)
        self.singularity_band = as_float(singularity_band, "singularity_band", low=0.0, high=1.0)
        self.regularisation = as_float(regularisation, "regularisation", low=0.0)
        self.wrench_regularisation = as_float(wrench_regularisation, "wrench_regularisation", low=0.0, low_open=True)
        self.force_regularisation = as_float(force_regularisation, "force_regularisation", low=0.0, low_open=True)
        self.release_weight = as_float(release_weight, "release_weight", low=0.0)
        self.slack_weight = as_float(slack_weight, "slack_weight", low=0.0, low_open=True)
        self._mass_args = (mass_estimate, mass_estimate_time_constant)
        self.release_acceleration = as_float(
            release_acceleration, "release_acceleration [m/s^2, rad/s^2]", low=0.0, low_open=True
        )
        if contact_switching not in CONTACT_SWITCHING:
            from ..errors import UnknownNameError

            raise UnknownNameError(contact_switching, CONTACT_SWITCHING, what="contact_switching")
        self.contact_switching = contact_switching
        if wrench_projector is None:
            wrench_projector = "kinematic" if contact_switching == "interpolate" else "dynamic"
        if wrench_projector not in ("dynamic", "kinematic"):
            from ..errors import UnknownNameError

            raise UnknownNameError(wrench_projector, ("dynamic", "kinematic"), what="wrench_projector")
        if wrench_projector == "dynamic" and contact_switching == "interpolate":
            raise InputError(
                "wrench_projector='dynamic' needs contact_switching='blend': an interpolated switch's "
                "fractional activation has no constrained inertia (use wrench_projector='kinematic')"
            )
        self.wrench_projector = wrench_projector
        # symmetric eigendecompositions in the compiled core (one thread) unless kernels='numpy'
        from .. import core

        self._eigh = core.symmetric_eig if self.kernels != "numpy" else np.linalg.eigh
        #: whether the cycle needs the joint-space projectors over the tasks and the contacts
        self._joint_space_projectors = not (formulation == "wrench" and wrench_projector == "dynamic")
        self._end_solvers: dict[tuple[float, ...], QPSolver] = {}
        self._soft_solvers: dict[int, tuple[QPSolver, QPSolver]] = {}
        self._end_solvers_of: QPSolver | None = None
        self._end_used: dict[tuple[float, ...], int] = {}  # the cycle each was last used at
        self._tril = np.tril_indices(robot.nv, -1)
        self._diag = np.diag_indices(robot.nv)
        self._factor_cache: tuple | None = None
        self._labels: tuple[str, ...] | None = None
        self._friction: dict[int, tuple[tuple[float, int], np.ndarray]] = {}  # per contact: its force rows
        self._joint_names = robot.joint_names
        self.implicit_damping = bool(implicit_damping)
        self.gain_levels = ("acceleration",) if formulation == "dynamics" else ("torque",)
        self.gain_margins = self.check_gains()
        # the projector over the tasks and the contacts (every task yields to an engaged contact)
        self.contacts = stack.contacts
        blocks = tuple(stack.block_sizes) + tuple(c.dim for c in self.contacts)
        self.projector = StackProjector(
            blocks, robot.nv, rtol=self.projector.rtol, singular_band=self.projector.singular_band, backend=self.kernels
        )
        nt, nc = len(stack), len(self.contacts)
        self._alpha = np.zeros((nt + nc, nt + nc))
        self._Pall = np.full((nt + nc, robot.nv, robot.nv), np.nan)
        self._Jall = np.empty((sum(blocks), robot.nv))
        self._ny = stack.dim
        self._nf = sum(c.n_forces for c in self.contacts)
        self._nl = sum(c.dim for c in self.contacts)  # the wrench formulation's lambda
        # the wrench formulation's projectors in the constrained inertia's metric (over the
        # tasks only: the contacts are in the metric)
        self._task_projector = StackProjector(
            tuple(stack.block_sizes), robot.nv, rtol=self.projector.rtol,
            singular_band=self.projector.singular_band, backend=self.kernels,
        )  # fmt: skip
        self._D = np.concatenate([np.zeros(6), robot.damping])
        #: the plant's mass over the model's, estimated on line (the model scaled by it)
        self.mass_estimate = MassEstimate(
            robot, [c.frame_id for c in self.contacts], self._mass_args[0], self._mass_args[1], self.control_dt, self._D
        )
        if self.mass_estimate.mode == "joints" and self.mass_estimate.free.size == 0:
            logger.warning(
                "mass_estimate='joints': every joint of %r holds a contact up, so the plant's mass cannot be "
                "estimated from the joints (it stays the model's); mass_estimate='loads' takes it from the "
                "feet's force sensors",
                robot.name,
            )
        self._mass = robot.mass
        self._clear_loads()
        self._warned_release: set[int] = set()
        # each contact's lowest point at q0 (standing: on the floor) [m], world z
        st0 = robot.state(robot.q0)
        self._floor_z = np.array([float(c.support_polygon(st0)[:, 2].min()) for c in self.contacts])
        self._activation_lag = 0.0
        self.last_problem: QPProblem | None = None
        self.solves = 0
        # the compiled cycle's forces: each contact's slice, and where its normal forces start
        offs = np.cumsum([0] + [c.n_forces for c in self.contacts])
        self._force_slices = [(c.name, slice(int(a), int(b))) for c, a, b in zip(self.contacts, offs[:-1], offs[1:])]
        self._load_starts = (offs[:-1] // 3).astype(np.intp)
        why_not = None
        if formulation == "wrench":
            why_not = "the floating-base wrench formulation runs in Python (the reference implementation)"
        elif contact_switching == "interpolate":
            why_not = "contact_switching='interpolate' runs in Python (the reference implementation)"
        elif type(self.solver) is not DualActiveSetSolver:
            why_not = (
                f"the solver {self.solver.name!r} runs in the Python path (the compiled cycle solves with its "
                "dual active-set solver, 'gi')"
            )
        self._setup_compiled_cycle(2, why_not)
        if default_budget and self._cycle is None:
            self.solver_budget = REFERENCE_SOLVER_BUDGET
        self.solves = 0  # counted from the core's own count from here
        if self._cycle is not None:
            self._moved_at = int(self._cycle.layout.moved.start)
        res = self._prime()
        self._initial_tau = None if res.fallback else res.tau.copy()

    def _prime(self) -> ControlResult:
        """The base's priming cycle (at q0, at rest, t = 0, no budget); its torque is kept as
        the safe torque before any valid cycle, and the contacts' load memory is cleared."""
        res = super()._prime()
        self._clear_loads()
        return res

    # ------------------------------------------------------------------ compiled cycle
    def _core_options(self, mode: int) -> Any:
        o = super()._core_options(mode)
        self._core_limit_options(o)
        o.damping = np.array(self._D[6:], dtype=float)
        o.control_dt = self.control_dt
        o.implicit_damping = self.implicit_damping
        o.priority_weight_ratio = self.priority_weight_ratio
        o.singularity_band = self.singularity_band
        o.regularisation = self.regularisation
        o.force_regularisation = self.force_regularisation
        o.release_weight = self.release_weight
        o.slack_weight = self.slack_weight
        o.mass_estimate = {"joints": 1, "loads": 2, "off": 0}[self.mass_estimate.mode]
        o.mass_estimate_time_constant = self.mass_estimate.time_constant
        o.mass = float(self._mass)
        self._core_solver_options(o)
        return o

    def _compiled_result(self, code: int, out: np.ndarray, t: float) -> ControlResult | None:
        cyc = self._cycle
        c = cyc.c
        if code == _SOLVER_FAILED:
            lay = cyc.layout
            W, E = out[lay.W], out[lay.E]
            res = ControlResult(
                np.zeros(self.n_act),
                status=c.status,
                fallback=True,
                solve_time=c.solve_time,
                iterations=c.iterations,
                message=c.message,
                task_commands=[W[r] for r in self._rows],
            )
            res.task_errors = [E[r] for r in self._rows]
            res.alpha = out[lay.alpha].reshape(lay.nt, lay.nt)
            return res
        if code < 0:
            return None  # a non-finite state or term: the Python path reports it
        lay = cyc.layout
        res = ControlResult._compiled(out, lay, "limited" if code == 2 else "ok", self._rows, self._force_slices)
        if code == 2:  # solved with joint bounds relaxed: the message says which
            res.message = c.message
        res._info = True  # solve time, iterations, active count: read from the buffer when asked
        res._label_fn = self._active_labels
        if out[self._moved_at] or self._check_loads:  # a switch may start or end: the load memory
            self._check_loads = False
            self._update_loads(out[lay.s], out[lay.loads], t, self._kinematic_state)
        else:  # no activation moved since the last solved cycle: the loads alone (read when needed)
            self._loads_out = out
        return res

    def _compiled_labels(self) -> tuple[str, ...]:
        """The compiled QP's inequality rows: torque limits, joint bounds, then per contact its
        point forces' rows and its load (its kinematic rows, never bounded in the ``dynamics``
        formulation with blend switching, are not rows there)."""
        labels = getattr(self, "_compiled_label_cache", None)
        if labels is None:
            out: list[str] = []
            if self.torque_limits:
                out += [f"tau[{j}]" for j in self._joint_names]
            if self.joint_bounds is not None:
                out += [f"ddq[{j}]" for j in self._joint_names]
            for c in self.contacts:
                out += [f"force[{c.name}][{p}]{e}" for p in range(c.n_points) for e in ("fz", "+x", "-x", "+y", "-y")]
                out.append(f"load[{c.name}]")
            labels = self._compiled_label_cache = tuple(out)
        return labels

    def _active_labels(self, flags: np.ndarray) -> tuple[str, ...]:
        return active_labels_of(self._compiled_labels(), flags)

    # ------------------------------------------------------------------ front end
    def _front_end(self, q: np.ndarray, dq: np.ndarray, t: float) -> CycleInputs:
        st = self.state
        st.update(q, dq, t, check=False)
        stack = self.stack
        alpha = stack.alpha_at(t)
        s = stack.contact_activation(t - self.activation_lag)
        terms = stack.evaluate(st, t, with_drift=self.needs_drift)
        nt = len(terms)
        r = 0
        for tt in terms:
            m = tt.jacobian.shape[0]
            self._Jall[r : r + m] = tt.jacobian
            r += m
        cterms = []
        for c in self.contacts:
            Jc, drift, G = c.terms(st)
            self._Jall[r : r + c.dim] = Jc
            r += c.dim
            cterms.append((Jc, drift, G))
        A = self._alpha
        A[:nt, :nt] = alpha
        A[:nt, nt:] = s[None, :]  # every task yields to an engaged contact
        if self._joint_space_projectors:
            P = self.projector.compute_unchecked(self._Jall, A, out=self._Pall)
        else:  # the wrench formulation's own, in the constrained metric (_dynamic_task_part)
            P = self._Pall  # NaN: not computed
        inputs = CycleInputs(st, t, alpha, terms, self._Jall[: stack.dim], P[:nt])
        inputs.contacts = (s, cterms)
        return inputs

    # ------------------------------------------------------------------ the QP
    def priority_factors(self, alpha: np.ndarray) -> np.ndarray:
        r = hierarchy_rank(alpha)
        expo = np.clip((r - r.max()) / 2.0, -4.0, 0.0)
        return self.priority_weight_ratio ** (expo - expo.min())

    def _command(self, inputs: CycleInputs) -> ControlResult:
        s = inputs.contacts[0]
        switching = [k for k in range(len(self.contacts)) if 0.0 < s[k] < 1.0]
        deadline: list[float | None] = [None]  # set when the cycle's first solve starts
        common = self._state_terms(inputs)
        if switching and self.contact_switching == "blend":
            res = self._blend_ends(inputs, switching, deadline, common)
        elif switching or self.contact_switching == "interpolate":
            res = self._solve(inputs, s, self.solver, deadline, common)
        else:  # every contact engaged or released: the solver of that set, warm from its last cycle
            res = self._solve(inputs, s, self._end_solver(s), deadline, common)
        est = self.mass_estimate
        if est.mode != "off":
            M0, nle0 = self._mass_terms
            est.remember(M0, nle0, inputs.state.dq, None if res.fallback else res.tau)
        if not res.fallback:
            assert res.contact_forces is not None
            loads = np.array([float(res.contact_forces[c.name][:, 2].sum()) for c in self.contacts])
            self._update_loads(s, loads, inputs.t, lambda: inputs.state)
            self._check_loads = True  # (the core's "moved" compares with its own last cycle)
            res.activation = s.copy()
        return res

    @property
    def activation_lag(self) -> float:
        """[s] the contacts' activations are read this long before the cycle's time (the
        rest of the cycle at its time): 0 in control; a twin with one control period
        measures what a switch alone does to the command (``Simulation.shadow``)."""
        return self._activation_lag

    @activation_lag.setter
    def activation_lag(self, value: float) -> None:
        self._activation_lag = as_float(value, "activation_lag [s]", low=0.0)

    def _engaging(self, k: int, t: float) -> bool:
        """Whether contact ``k``'s running switch at ``t`` is an engagement."""
        t = t - self.activation_lag
        for sw in self.stack.contact_schedule(self.contacts[k].name).switches:
            if sw.t1 < t < sw.t2:
                return sw.target == 1.0
        return False

    def _state_terms(self, inputs: CycleInputs) -> tuple:
        """What every QP of the cycle shares: M (with the implicit damping), h, M^-1
        (``wrench``), the priority factors, and the ``dynamics`` damping scales (each task's
        unprojected largest J J^T eigenvalue, the QP's scale)."""
        st = inputs.state
        M = st.mass_matrix.copy()
        il = self._tril
        M[il] = M.T[il]  # Pinocchio fills the upper triangle
        nle = st.nonlinear_effects
        est = self.mass_estimate
        alpha = est.update(M, nle, st.dq, inputs.t) if est.mode != "off" else est.alpha
        self._mass_terms = (M, nle)  # unscaled: what the estimate compares next cycle
        M = alpha * M  # (a new array: the one kept stays unscaled and undamped)
        nle = alpha * nle
        if self.implicit_damping:
            M[self._diag] += self.control_dt * self._D
        h = nle + self._D * st.dq
        Minv = Lm = None
        if self.formulation == "wrench":  # M^-1 = Lm Lm^T, Lm = C^-T (Cholesky M = C C^T)
            Lm = np.linalg.inv(np.linalg.cholesky(M)).T
            Minv = Lm @ Lm.T
        key = (inputs.alpha.tobytes(), tuple(t._rev for t in self.stack.tasks))
        if self._factor_cache is None or self._factor_cache[0] != key:
            factors = self.priority_factors(inputs.alpha)
            wmaxes = [factors[i] * float(np.max(np.diag(t.weight.matrix))) for i, t in enumerate(self.stack.tasks)]
            self._factor_cache = (key, factors, wmaxes)
        factors, wmaxes = self._factor_cache[1], self._factor_cache[2]
        gmaxes: list[float] = []
        hscale = 1.0
        if self.formulation == "dynamics":
            eigh = self._eigh
            gmaxes = [max(float(eigh(tt.jacobian @ tt.jacobian.T)[0][-1]), 1e-12) for tt in inputs.terms]
            hscale = max((w * gm**2 for w, gm in zip(wmaxes, gmaxes)), default=1.0)
        return M, h, Minv, factors, gmaxes, hscale, {}, Lm

    def _end_solver(self, s_end: np.ndarray) -> QPSolver:
        """The solver of one set of engaged contacts (each keeps its own warm start: a blend's
        ends are the sets before and after the switch, solved at every cycle of it); the
        controller's ``solver`` serves the first set, copies of it the others."""
        key = tuple(float(v) for v in s_end)
        if self._end_solvers and self._end_solvers_of is not self.solver:
            self._end_solvers.clear()  # the controller's solver was replaced
        self._end_solvers_of = self.solver
        solver = self._end_solvers.get(key)
        if solver is None:
            if not self._end_solvers:
                solver = self.solver
            else:
                solver = copy.copy(self.solver)
                solver.reset()
            self._end_solvers[key] = solver
        elif self._end_used.get(key, -2) < self.cycles - 1:
            solver.reset()  # its warm start is from another time: a cold start converges sooner
        self._end_used[key] = self.cycles
        return solver

    def _blend_ends(
        self, inputs: CycleInputs, switching: list[int], deadline: list[float | None], common: tuple
    ) -> ControlResult:
        """The cycle of ``contact_switching="blend"``: the QP at every end of the running
        switches, blended with the product of ``s`` (engaged end) or ``1 - s``.

        The ends of a release: the contact engaged, and released (the foot free, no force).
        The ends of an engagement: the contact engaged, and held without a load (the foot
        is on the floor: it stays still while its load grows from zero)."""
        s, cterms = inputs.contacts
        nt = len(self.stack)
        engaging = {k: self._engaging(k, inputs.t) for k in switching}
        A = self._alpha.copy()
        projectors: dict[bytes, np.ndarray] = {}
        results = []
        weights = []
        for end in itertools.product((0.0, 1.0), repeat=len(switching)):
            s_end = s.copy()  # the contacts held (1) or free (0): projectors, drift, rows
            load = s.copy()  # their load bounds' factor
            for k, v in zip(switching, end):
                s_end[k] = 1.0 if (v or engaging[k]) else 0.0
                load[k] = v
            weights.append(float(np.prod([s[k] if v else 1.0 - s[k] for k, v in zip(switching, end)])))
            key = s_end.tobytes()
            if key not in projectors:
                if self._joint_space_projectors:
                    A[:nt, nt:] = s_end[None, :]
                    projectors[key] = self.projector.compute_unchecked(self._Jall, A)[:nt]
                else:  # not used (NaN): _dynamic_task_part computes its own
                    projectors[key] = self._Pall[:nt]
            sub = CycleInputs(inputs.state, inputs.t, inputs.alpha, inputs.terms, inputs.jacobian, projectors[key])
            sub.contacts = (s_end, cterms)
            res = self._solve(sub, s_end, self._end_solver(load), deadline, common, load=load)
            if res.fallback:
                res.message += f" (at the end s = {s_end.tolist()} of a contact switch)"
                return res
            results.append(res)
        w = np.asarray(weights)
        main = results[int(np.argmax(w))]
        tau = sum(wi * r.tau for wi, r in zip(w, results))
        ddq = sum(wi * r.ddq for wi, r in zip(w, results))
        forces: dict[str, np.ndarray] = {
            c.name: np.asarray(sum(wi * r.contact_forces[c.name] for wi, r in zip(w, results)))  # type: ignore[index]
            for c in self.contacts
        }
        commands = [np.asarray(sum(wi * r.task_commands[i] for wi, r in zip(w, results))) for i in range(nt)]
        out = ControlResult(
            np.asarray(tau),
            status="ok",
            solve_time=sum(r.solve_time for r in results),
            iterations=sum(r.iterations for r in results),
            active=main.active,
            task_commands=commands,
            ddq=np.asarray(ddq),
        )
        out.contact_forces = forces
        return out

    def _solve(
        self,
        inputs: CycleInputs,
        s: np.ndarray,
        solver: QPSolver,
        deadline: list[float | None],
        common: tuple,
        load: np.ndarray | None = None,
    ) -> ControlResult:
        """Assemble and solve the QP at activations ``s`` (on ``inputs.projectors``); the
        contacts' load bounds ``load * F`` (default ``s * F``)."""
        if load is None:
            load = s
        st = inputs.state
        stack = self.stack
        cterms = inputs.contacts[1]
        nv, n = self.robot.nv, self.n_act
        ny, nf = self._ny, self._nf
        wrench = self.formulation == "wrench"
        # the wrench formulation's projectors in the constrained dynamics' metric (see
        # _dynamic_task_part; only with blend switching, whose ends hold or free each contact)
        # or in the joint space, the contacts held by lambda
        dyn = wrench and not self._joint_space_projectors
        lam = wrench and not dyn
        nl = self._nl if lam else 0
        nx = ny + nf + nl
        M, h, Minv, factors, gmaxes, hscale = common[:6]
        # the drift compensation a0: J_c a0 = -dJ_c v exactly for the fully engaged contacts
        # (their rows are then redundant), and for a contact being switched (0 < s < 1) its
        # s-scaled drift -s dJ_c v with the weight s / (1 - s): a0 is continuous in s (exact
        # as s -> 1, no constraint as s -> 0; a contact joining or leaving the set at once
        # would step the torque)
        parts = common[6]  # the task part depends on s only: shared by a blend's ends of equal s
        key = s.tobytes()
        cached = parts.get(key)
        if cached is not None:
            a0, H0, g, B, MB, commands = cached
            H = H0.copy()
        else:
            engaged = [k for k in range(len(self.contacts)) if s[k] > 0.0]
            a0 = np.zeros(nv)
            if engaged and not wrench:
                a0 = self._drift_compensation(s, cterms, engaged)
            if dyn:
                a0, dyn_maps = self._dynamic_task_part(inputs, engaged, common[7])
            H = np.zeros((nx, nx))
            g = np.zeros(nx)
            B = np.zeros((nv, ny))  # ddq = a0 + B y
            MB = np.zeros((nv, ny))  # M ddq's part in y
            commands = []
            r = 0
            for i, (task, tt) in enumerate(zip(stack.tasks, inputs.terms)):
                m = tt.jacobian.shape[0]
                J = tt.jacobian
                PJt = None if dyn else inputs.projectors[i] @ J.T
                W = task.weight.matrix * factors[i]
                sl = slice(r, r + m)
                if self.formulation == "dynamics":
                    assert PJt is not None
                    B[:, sl] = PJt
                    MB[:, sl] = M @ PJt
                    a_star = task.acceleration(tt)
                    b = a_star - tt.drift - J @ a0
                    Gm = J @ PJt
                    Gm = 0.5 * (Gm + Gm.T)
                    ev, U = self._eigh(Gm)
                    ev = np.clip(ev, 0.0, None)
                    # the damping of the weak directions (below the band, relative to the task's
                    # unprojected J J^T: a task the contacts or the tasks above leave no authority
                    # is damped towards y = 0), and a floor on the QP's own scale (the top task's
                    # curvature): the directions P_i J_i^T maps to nothing (an inactive or blocked
                    # task) have no cost of their own, and the QP stays strictly convex with a
                    # condition number of at most 1 / regularisation
                    gmax = gmaxes[i]
                    lam2 = np.maximum(0.0, (self.singularity_band**2) * gmax - ev)
                    R = (U * (ev * lam2 + self.regularisation * hscale)) @ U.T
                    H[sl, sl] = Gm @ W @ Gm + R
                    g[sl] = -Gm @ W @ b
                    commands.append(a_star)
                else:
                    assert Minv is not None
                    if dyn:
                        B[:, sl] = dyn_maps[i]
                        MB[:, sl] = M @ dyn_maps[i]
                        Hw = dyn_maps[i].T @ MB[:, sl]
                    else:
                        assert PJt is not None
                        B[:, sl] = Minv @ PJt
                        MB[:, sl] = PJt
                        Hw = PJt.T @ Minv @ PJt
                    w_star = task.wrench(tt)
                    # the regularisation on the task's own, unprojected mobility (J M^-1 J^T):
                    # a task the contacts or the tasks above block (P_i J_i^T = 0: a swing foot's
                    # task while that foot is a contact) keeps a strictly convex block; on the
                    # projected one its wrench is a free variable of no cost (arbitrary: 67 N in
                    # the task commands at a measured state of g1-foot-switch, whose QP's
                    # condition number was 1.6e18; 5.3e7 with this floor)
                    scale = max(float(np.einsum("ij,jk,ik->", J, Minv, J)) / m, 1e-12 / self._mass)
                    Hm = W @ Hw + self.wrench_regularisation * scale * np.eye(m) * float(np.max(np.diag(W)))
                    Hm = 0.5 * (Hm + Hm.T)
                    H[sl, sl] = Hm
                    g[sl] = -Hm @ w_star
                    commands.append(w_star)
                r += m
            parts[key] = (a0, H.copy(), g, B, MB, commands)
        # contact forces: the generalized force of the floor, regularisation
        F = np.zeros((nv, nf))
        off = ny
        # forces regularised towards zero (a unique distribution), more as a contact is released
        reg = self.force_regularisation / self._mass**2
        fsl = []
        for k, c in enumerate(self.contacts):
            Jc, drift, G = cterms[k]
            sl = slice(off, off + c.n_forces)
            F[:, sl.start - ny : sl.stop - ny] = Jc.T @ G
            H[sl, sl] += reg * (1.0 + self.release_weight * (1.0 - load[k])) * np.eye(c.n_forces)
            fsl.append(sl)
            off += c.n_forces
        # generalized force Gamma = K x + k0 (base rows 0, actuated rows tau)
        # wrench: the contact-consistency wrenches lambda (they hold the contacts as the tasks
        # push; pulled to zero as a contact is released), acceleration M^-1 J_c^T lambda
        L = np.zeros((nv, nl))
        Bl = np.zeros((nv, nl))
        if lam:
            off = ny + nf
            for k, c in enumerate(self.contacts):
                Jc = cterms[k][0]
                sl = slice(off, off + c.dim)
                L[:, sl.start - ny - nf : sl.stop - ny - nf] = Jc.T
                Bl[:, sl.start - ny - nf : sl.stop - ny - nf] = Minv @ Jc.T
                Hl = Jc @ Minv @ Jc.T
                base = self.wrench_regularisation * float(np.trace(Hl)) / c.dim
                pull = self.release_weight * (1.0 - s[k]) / max(s[k], 1e-6)
                H[sl, sl] += base * np.eye(c.dim) + pull * Hl
                off += c.dim
        K = np.hstack([MB, -F, L])
        k0 = M @ a0 + h
        A_eq = K[:6]
        b_eq = -k0[:6]
        rows: list[np.ndarray] = []
        lo: list[np.ndarray] = []
        hi: list[np.ndarray] = []
        labels: list[str] = []
        want = self._labels is None  # the rows' names: the same at every cycle
        names = self._joint_names
        if self.torque_limits:
            rows.append(K[6:])
            lo.append(-self.tau_limit - k0[6:])
            hi.append(self.tau_limit - k0[6:])
            if want:
                labels += [f"tau[{j}]" for j in names]
        if self.joint_bounds is not None:
            ql, qh = self.joint_bounds.acceleration_bounds(st.q[7:], st.dq[6:])
            Cj = np.zeros((n, nx))
            Cj[:, :ny] = B[6:]
            Cj[:, ny + nf :] = Bl[6:]
            rows.append(Cj)
            lo.append(np.maximum(ql - a0[6:], -_INF))
            hi.append(np.minimum(qh - a0[6:], _INF))
            if want:
                labels += [f"ddq[{j}]" for j in names]
        for k, c in enumerate(self.contacts):
            Jc, drift, G = cterms[k]
            Cc = np.zeros((c.dim, nx))
            Cc[:, :ny] = Jc @ B
            Cc[:, ny + nf :] = Jc @ Bl
            rhs = -(Jc @ a0 + drift)
            redundant = s[k] >= 1.0 and (self.formulation == "dynamics" or dyn)
            active = s[k] > 0.0 and not redundant
            # rows normalised: while a contact is being released or engaged the tasks'
            # projectors leave it a share ~ (1 - s) of their motion, and the rows are that
            # small; a row of no size holds by construction (J_c P_i = 0) and is dropped
            norms = np.linalg.norm(Cc, axis=1)
            scale = 1e-12 * (1.0 + float(np.abs(B).max()) * float(np.abs(Jc).max()))
            keep = active & (norms > scale)
            Cc[keep] /= norms[keep, None]
            # while the contact is being released its acceleration may leave zero by at most
            # release_acceleration (1 - s) / s: held at s = 1, free as s -> 0, continuous in
            # between (an equality up to s = 0 would free the foot in one cycle); a contact
            # being engaged is held from its first cycle (the foot is on the floor: a slack
            # there lets the QP trade the foot's acceleration against the floor's stiffness,
            # which oscillates)
            releasing = bool(s[k] < self._s_prev[k])  # False while _s_prev is NaN
            slack = 0.0
            if releasing:
                slack = np.inf if s[k] <= 0.0 else self.release_acceleration * (1.0 - s[k]) / s[k]
            nn = np.where(keep, norms, 1.0)
            lo.append(np.where(keep, np.maximum((rhs - slack) / nn, -_INF), -_INF))
            hi.append(np.where(keep, np.minimum((rhs + slack) / nn, _INF), _INF))
            rows.append(Cc)
            if want:
                labels += [f"contact[{c.name}][{a}]" for a in range(c.dim)]
            # point forces: f_z >= 0, the inscribed friction pyramid; the contact's load bound
            Cf = self._friction_rows(k, fsl[k], nx)
            lf = np.full(5 * c.n_points + 1, -_INF)
            uf = np.zeros(5 * c.n_points + 1)
            lf[0:-1:5] = 0.0
            uf[0:-1:5] = _INF
            uf[-1] = load[k] * self._load_bound(k, s[k], c.f_max)
            rows.append(Cf)
            lo.append(lf)
            hi.append(uf)
            if want:
                labels += [
                    f"force[{c.name}][{p}]{e}" for p in range(c.n_points) for e in ("fz", "+x", "-x", "+y", "-y")
                ]
                labels.append(f"load[{c.name}]")
        if lam:  # a released contact's lambda is zero
            off = ny + nf
            Cl = np.zeros((nl, nx))
            Cl[:, off:] = np.eye(nl)
            lo_l = np.full(nl, -_INF)
            hi_l = np.full(nl, _INF)
            r0 = 0
            for k, c in enumerate(self.contacts):
                if s[k] <= 0.0:
                    lo_l[r0 : r0 + c.dim] = hi_l[r0 : r0 + c.dim] = 0.0
                if want:
                    labels += [f"lambda[{c.name}][{a}]" for a in range(c.dim)]
                r0 += c.dim
            rows.append(Cl)
            lo.append(lo_l)
            hi.append(hi_l)
        C = np.vstack(rows)
        problem = QPProblem(
            0.5 * (H + H.T),
            g,
            C,
            np.concatenate(lo),
            np.concatenate(hi),
            A=A_eq,
            b=b_eq,
            row_labels=self._row_labels(labels),
        )
        self.last_problem = problem
        if deadline[0] is None and self.solver_budget is not None:  # the cycle's solves share it, from its start
            now = time.perf_counter()
            deadline[0] = (self._t_start if 0.0 < self._t_start <= now else now) + self.solver_budget
        sol = solver.solve(problem, deadline=deadline[0])
        self.solves += 1
        limited = ""
        if not sol.found and sol.failure == "infeasible" and self.joint_bounds is not None:
            # the rows cannot all hold (certified): the joint bounds take a slack each, the
            # other rows held as before
            labels_ = problem.row_labels or ()
            ne = problem.n_eq
            cert = ", ".join(labels_[k - ne] if k >= ne else f"base[{k}]" for k in sol.extras.get("conflict", ()))
            soft, rb = self._soft_problem(problem, n)
            sol = self._soft_solver(solver).solve(soft, deadline=deadline[0])
            self.solves += 1
            if sol.found and sol.x is not None:
                xs = polish(soft, sol.x, passes=8) if self.formulation == "dynamics" else None
                xs = sol.x if xs is None else xs
                slk = xs[problem.nx :]
                parts = []
                for j in range(n):
                    bnd = (problem.l if slk[j] > 0.0 else problem.u)[rb + j] + a0[6 + j]
                    if abs(slk[j]) > 1e-6 * (1.0 + abs(bnd)):
                        parts.append(
                            f"ddq[{self._joint_names[j]}] {'>=' if slk[j] > 0 else '<='} {bnd:.4g} rad/s^2 missed by "
                            f"{abs(slk[j]):.3g}"
                        )
                limited = (
                    f"the joint bounds cannot all hold with the torque available ({cert}): "
                    + (", ".join(parts) if parts else "each missed by less than 1e-6 of its bound")
                    + "; the closest feasible torque was sent"
                )
                sol.x = xs[: problem.nx].copy()
        if not sol.found or sol.x is None:
            return ControlResult(
                np.zeros(n),
                status=f"QP {sol.failure or 'failed'}",
                fallback=True,
                solve_time=sol.solve_time,
                iterations=sol.iterations,
                message=f"the whole-body QP failed: {sol.reason or sol.status}",
                task_commands=commands,
            )
        # dynamics: the exact optimum of the solver's active set (the compiled cycle's too:
        # the two agree to rounding, not to the solver's tolerance); the wrench formulation,
        # which has no compiled cycle, keeps the solver's answer (the polish doubled its cycle)
        xp = polish(problem, sol.x, passes=8) if self.formulation == "dynamics" and not limited else None
        x = sol.x if xp is None else xp
        tau = K[6:] @ x + k0[6:]
        if self.torque_limits:  # the solver meets the limits to its tolerance: that residue removed exactly
            np.clip(tau, -self.tau_limit, self.tau_limit, out=tau)
        ddq = a0 + B @ x[:ny] + Bl @ x[ny + nf :]
        forces = {c.name: x[fsl[k]].reshape(-1, 3).copy() for k, c in enumerate(self.contacts)}
        res = ControlResult(
            tau,
            status="limited" if limited else "ok",
            message=limited,
            solve_time=sol.solve_time,
            iterations=sol.iterations,
            active=problem.active_rows(x),
            task_commands=commands,
            ddq=ddq,
        )
        res.contact_forces = forces
        return res

    def _soft_problem(self, problem: QPProblem, n: int) -> tuple[QPProblem, int]:
        """``problem`` with a slack on each joint bound's row (its variables ``[x; s]``, the
        slacks weighted ``slack_weight`` times H's largest diagonal entry); and the first
        joint bound's row."""
        nx = problem.nx
        rb = n if self.torque_limits else 0
        H = np.zeros((nx + n, nx + n))
        H[:nx, :nx] = problem.H
        H[nx:, nx:] = np.eye(n) * (self.slack_weight * float(np.max(np.diagonal(problem.H))))
        C = np.zeros((problem.n_in, nx + n))
        C[:, :nx] = problem.C
        C[rb : rb + n, nx:] = np.eye(n)
        assert problem.A is not None
        A = np.hstack([problem.A, np.zeros((problem.n_eq, n))])
        g = np.concatenate([problem.g, np.zeros(n)])
        return QPProblem(H, g, C, problem.l, problem.u, A=A, b=problem.b, row_labels=problem.row_labels), rb

    def _soft_solver(self, solver: QPSolver) -> QPSolver:
        """The solver of an end's soft problem (its own warm start)."""
        out = self._soft_solvers.get(id(solver))
        if out is None or out[0] is not solver:
            twin = copy.copy(solver)
            twin.reset()
            out = self._soft_solvers[id(solver)] = (solver, twin)
        return out[1]

    def _dynamic_task_part(
        self, inputs: CycleInputs, engaged: list[int], Lm: np.ndarray
    ) -> tuple[np.ndarray, list[np.ndarray]]:
        r"""The ``wrench`` formulation's task maps in the constrained dynamics' metric.

        With the contacts ``c`` held, a generalized force ``G`` accelerates the robot by
        :math:`\ddot q = N G + a_0`, :math:`N = M^{-1} - M^{-1} J_c^T (J_c M^{-1} J_c^T)^{-1}
        J_c M^{-1}` (the contact-consistent inverse inertia, symmetric, positive
        semi-definite), :math:`a_0 = -M^{-1} J_c^T (J_c M^{-1} J_c^T)^{-1} \dot J_c v`. The
        generalized projector is computed on :math:`\hat J_i = J_i L` (:math:`L L^T = N`)
        and task ``i`` pushes with the generalized force :math:`G_i = M B_i w_i`, whose
        acceleration is :math:`N G_i = B_i w_i`, :math:`B_i = L \hat P_i \hat J_i^T` (:math:`N M
        L = L`): a task ``h``
        above it (:math:`\alpha_{h,i} = 1`) sees :math:`J_h B_i = \hat J_h \hat P_i
        \hat J_i^T = 0`, whatever wrench the QP gives task ``i``, and the contacts hold by
        construction (:math:`J_c L = 0`). Any factor :math:`L L^T = N` serves (the proof
        uses nothing else): with :math:`M^{-1} = L_m L_m^T` (Cholesky) and :math:`Y = J_c
        L_m`, :math:`L = L_m (I - Y^T (Y Y^T)^{-1} Y)`. Returns ``a0`` and the maps ``B_i``."""
        a0 = np.zeros(self.robot.nv)
        L = Lm
        if engaged:
            cterms = inputs.contacts[1]
            Jc = np.vstack([cterms[k][0] for k in engaged])
            dr = np.concatenate([cterms[k][1] for k in engaged])
            Y = Jc @ Lm
            S = Y @ Y.T  # J_c M^-1 J_c^T
            LY = Lm @ Y.T  # M^-1 J_c^T
            L = Lm - LY @ np.linalg.solve(S, Y)
            a0 = -LY @ np.linalg.solve(S, dr)
        Jh = inputs.jacobian @ L
        P = self._task_projector.compute_unchecked(Jh, inputs.alpha)
        maps = []
        r = 0
        for i, tt in enumerate(inputs.terms):
            m = tt.jacobian.shape[0]
            maps.append(L @ (P[i] @ Jh[r : r + m].T))
            r += m
        return a0, maps

    def _friction_rows(self, k: int, sl: slice, nx: int) -> np.ndarray:
        """Contact ``k``'s force rows (f_z >= 0 at each point, its friction pyramid, the
        load), built once per friction coefficient."""
        c = self.contacts[k]
        cached = self._friction.get(k)
        if cached is not None and cached[0] == (c.mu, nx):
            return cached[1]
        mu = c.mu / np.sqrt(2.0)
        Cf = np.zeros((5 * c.n_points + 1, nx))
        for p in range(c.n_points):
            ix, iy, iz = sl.start + 3 * p, sl.start + 3 * p + 1, sl.start + 3 * p + 2
            Cf[5 * p, iz] = 1.0
            Cf[5 * p + 1, [ix, iz]] = [1.0, -mu]
            Cf[5 * p + 2, [ix, iz]] = [-1.0, -mu]
            Cf[5 * p + 3, [iy, iz]] = [1.0, -mu]
            Cf[5 * p + 4, [iy, iz]] = [-1.0, -mu]
            Cf[-1, iz] = 1.0
        Cf.setflags(write=False)
        self._friction[k] = ((c.mu, nx), Cf)
        return Cf

    def _row_labels(self, labels: list[str]) -> tuple[str, ...]:
        if self._labels is None:
            self._labels = tuple(labels)
        return self._labels

    def _drift_compensation(self, s: np.ndarray, cterms: list, engaged: list[int]) -> np.ndarray:
        nv = self.robot.nv
        full = [k for k in engaged if s[k] >= 1.0]
        part = [k for k in engaged if s[k] < 1.0]
        if full:
            JF = np.vstack([cterms[k][0] for k in full])
            dF = np.concatenate([cterms[k][1] for k in full])
            if not part:
                # the least-norm a with J_F a = -dJ_F v; by the normal equations when J_F
                # has full row rank and is well conditioned (4x cheaper than an SVD)
                A = JF @ JF.T
                try:
                    L = np.linalg.cholesky(A)
                    d = np.diag(L)
                    if float(d.min()) > 1e-5 * float(d.max()):
                        return -JF.T @ np.linalg.solve(A, dF)
                except np.linalg.LinAlgError:
                    pass  # dependent contact rows: the SVD below
            U, sv, Vt = np.linalg.svd(JF, full_matrices=bool(part))  # the null space only if needed
            rank = int(np.sum(sv > 1e-10 * max(float(sv[0]), 1e-300)))
            aF = -Vt[:rank].T @ ((U[:, :rank].T @ dF) / sv[:rank])
            if not part:
                return aF
            N = Vt[rank:].T  # an orthonormal basis of J_F's null space
        else:
            aF, N = np.zeros(nv), np.eye(nv)
        if not part or N.shape[1] == 0:
            return aF
        A = np.eye(N.shape[1])
        rhs = np.zeros(N.shape[1])
        for k in part:
            Jk, dk = cterms[k][0], cterms[k][1]
            w = s[k] / (1.0 - s[k])
            JN = Jk @ N
            A += w * JN.T @ JN
            rhs += w * JN.T @ (Jk @ aF + s[k] * dk)
        return aF - N @ np.linalg.solve(A, rhs)

    def _load_bound(self, k: int, s: float, f_max: float) -> float:
        """F_c: f_max, or while a release runs the load when it started."""
        if s < 1.0 and np.isfinite(self._release_load[k]):
            return float(min(f_max, self._release_load[k]))
        return f_max

    def _clear_loads(self) -> None:
        """Forget every contact's load memory (Python floats: read every cycle, no numpy call)."""
        nc = len(self.contacts)
        self._loads = np.zeros(nc)  # each contact's normal load [N] at the last valid cycle
        self._check_loads = True  # the next compiled cycle updates the memory whatever moved
        self._release_load = [math.nan] * nc  # the load when a running release started
        self._s_prev = [math.nan] * nc  # the activations of the last valid cycle

    @property
    def solves(self) -> int:
        """QP solves since construction or :meth:`reset` (a cycle of a contact switch solves one
        QP per end; the compiled cycle's are counted by the core)."""
        cyc = getattr(self, "_cycle_built", None)  # (kept while a replaced solver runs the Python path)
        return self._solves + (cyc.c.solves - self._core_solves0 if cyc is not None else 0)

    @solves.setter
    def solves(self, value: int) -> None:
        cyc = getattr(self, "_cycle_built", None)
        self._solves = int(value)
        self._core_solves0 = int(cyc.c.solves) if cyc is not None else 0

    @property
    def _loads(self) -> Any:
        """Each contact's commanded normal load [N] at the last valid cycle."""
        if self._loads_out is not None:  # a compiled cycle's, in its buffer
            self._loads_value = self._loads_out[self._cycle_built.layout.loads]
            self._loads_out = None
        return self._loads_value

    @_loads.setter
    def _loads(self, value: Any) -> None:
        self._loads_value = value
        self._loads_out = None

    def _update_loads(self, s: np.ndarray, loads: np.ndarray, t: float, state: Any) -> None:
        """Each contact's load memory after a valid cycle at ``t`` (``loads``: the commanded
        normal loads [N], kept as given, not copied; ``state()``: the cycle's
        :class:`~gproj_qp.RobotState`, read only when a switch starts)."""
        sl = s.tolist()
        if sl == self._s_prev:  # no activation moved: no switch starts or ends (NaN is never equal)
            self._loads = loads
            return
        for k, sk in enumerate(sl):
            prev = self._s_prev[k]
            if sk < 1.0 and (not math.isfinite(prev) or prev >= 1.0) and not math.isfinite(self._release_load[k]):
                # a release starts: keep the load it starts from (a margin for the cycle's own change)
                self._release_load[k] = 1.05 * float(self._loads[k]) + 1e-3
                self._check_support(k, s, t, state())
            if sk > 0.0 and prev == 0.0:
                self._check_touching(k, t, state())  # an engagement starts
            if sk >= 1.0 or sk == 0.0:
                self._release_load[k] = math.nan
        self._loads = loads
        self._s_prev = sl

    #: [m] how far above the floor a contact may start an engagement without a warning
    TOUCH_TOLERANCE = 2e-3

    def _check_touching(self, k: int, t: float, state: Any) -> None:
        """Warn when a contact's engagement starts with it above the floor (its lowest point
        higher than at q0, standing): the controller holds it where it is and loads it, the
        plant lets it fall on the floor, an impact however smooth the switch."""
        c = self.contacts[k]
        h = float(c.support_polygon(state)[:, 2].min()) - self._floor_z[k]
        if h > self.TOUCH_TOLERANCE and self.activation_lag == 0.0:  # (a lagging twin measures, silently)
            logger.warning(
                "engaging contact %r at t = %.3f s with it %.1f mm above the floor: it will hit the floor "
                "(put it down first, with a task)",
                c.name, t, 1e3 * h,
            )  # fmt: skip

    def _check_support(self, k: int, s: np.ndarray, t: float, state: Any) -> None:
        """Warn once when a contact is released while the centre of mass is outside the
        support left by the other engaged contacts (the robot will fall)."""
        others = [j for j in range(len(self.contacts)) if j != k and s[j] >= 1.0]
        if not others or k in self._warned_release or self.activation_lag != 0.0:
            return
        pts = np.vstack([self.contacts[j].support_polygon(state)[:, :2] for j in others])
        com = state.com()[0][:2]
        d = _distance_outside(pts, com)
        if d > 0.0:
            self._warned_release.add(k)
            logger.warning(
                "releasing contact %r at t = %.3f s with the centre of mass %.3f m outside the support of %s: "
                "the robot will fall (move the centre of mass over the support first)",
                self.contacts[k].name, t, d, [self.contacts[j].name for j in others],
            )  # fmt: skip

    # ------------------------------------------------------------------ faults
    def safe_torque(self) -> np.ndarray:
        """A floating base has no safe gravity compensation: a failed cycle repeats the last
        valid torque (flagged, every time); before any valid cycle, the torque that holds
        the robot at rest at its q0 (solved at construction), else zero."""
        if self._last_good_tau is not None:
            return self._last_good_tau.copy()
        if self._initial_tau is not None:
            return self._initial_tau.copy()  # standing at q0 (see _prime)
        return np.zeros(self.n_act)

    @property
    def mass_scale(self) -> float:
        """The estimate of the plant's mass over the model's (the model's inertia and gravity
        are scaled by it; 1 with ``mass_estimate="off"`` unless set)."""
        if self._cycle is not None:
            return float(self._cycle.c.mass_scale)
        return self.mass_estimate.alpha

    @mass_scale.setter
    def mass_scale(self, value: float) -> None:
        if self.mass_estimate.mode != "off":
            raise InputError(
                f"mass_scale is estimated here (mass_estimate={self.mass_estimate.mode!r}); it is set only with "
                "mass_estimate='off'"
            )
        a = as_float(value, "mass_scale", low=0.5, high=2.0)
        self.mass_estimate.alpha = a
        if self._cycle is not None:
            self._cycle.c.mass_scale = a

    def observe_loads(self, loads: Any) -> None:
        """The contacts' measured normal loads [N] (one per contact, in the stack's order, or a
        mapping by name), for the next cycle's mass estimate (``mass_estimate="loads"``: the
        robot's foot force sensors; the simulation passes the plant's)."""
        if isinstance(loads, dict):
            try:
                vals = [float(loads[c.name]) for c in self.contacts]
            except KeyError as exc:
                names = [c.name for c in self.contacts]
                raise InputError(f"observe_loads: no load for contact {exc}; contacts: {names}") from None
        else:
            vals = [float(x) for x in np.ravel(np.asarray(loads, dtype=float))]
            if len(vals) != len(self.contacts):
                raise InputError(f"observe_loads: need {len(self.contacts)} loads [N], got {len(vals)}")
        total = float(np.sum(vals))
        self.mass_estimate.observe_loads(total)
        if self._cycle is not None:
            self._cycle.c.observe_loads(total)

    def reset(self) -> None:
        super().reset()
        self.mass_estimate.reset()
        self.solver.reset()
        self._end_solvers.clear()
        self._end_used.clear()
        self._clear_loads()
        self._warned_release.clear()
        if self._cycle is not None:
            self._cycle.c.reset()
        self.solves = 0

    def describe(self) -> str:
        return (
            f"whole-body QP ({self.formulation}), {len(self.stack)} tasks, {len(self.contacts)} contacts, "
            f"torque limits x{self.torque_limit_scale:g}"
        )


def _hull(points: np.ndarray) -> np.ndarray:
    """The convex hull of 2-D points, counter-clockwise (monotone chain)."""
    pts = sorted(map(tuple, np.round(np.asarray(points, dtype=float), 12)))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list = []
    for q in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    upper: list = []
    for q in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    return np.array(lower[:-1] + upper[:-1])


def _distance_outside(points: np.ndarray, p: np.ndarray) -> float:
    """How far [m] the 2-D point ``p`` lies outside the convex hull of ``points`` (0 inside):
    the largest signed distance to the hull's edges (a lower bound near its corners)."""
    hull = _hull(points)
    if len(hull) < 3:
        return float(np.min(np.linalg.norm(np.asarray(points)[:, :2] - p, axis=1)))
    worst = -np.inf
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        e = b - a
        nrm = np.array([e[1], -e[0]]) / max(np.linalg.norm(e), 1e-12)  # outward for a counter-clockwise hull
        worst = max(worst, float(nrm @ (p - a)))
    return max(worst, 0.0)
