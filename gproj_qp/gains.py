r"""Gains scaled to the robot, and the stability of the sampled control loop.

**Why gains can be unstable.** A torque-level task law :math:`w = K_p e + K_d \dot e`
commanded through :math:`\tau = J^T w` gives the task dynamics
:math:`\ddot x = A\,(K_p e + K_d \dot e)` with the *mobility* :math:`A = J M^{-1} J^T`
(1/kg, 1/(kg m^2)). The controller samples the state every control period :math:`T` and
holds its torque (zero-order hold) while the plant integrates. For one joint of inertia
:math:`m`, without plant damping, with :math:`a = T k_d / m` and :math:`b = T^2 k_p / m`,
the loop :math:`x_{k+1} = x_k + T v_{k+1}`, :math:`v_{k+1} = v_k - (b/T) x_k - a v_k` has
the characteristic polynomial :math:`z^2 - (2 - a - b) z + (1 - a)`, stable (Jury) if and
only if :math:`2 T k_d + T^2 k_p < 4 m`: a light distal joint is where it bites. The
issue's iiwa wrist (about 0.001 kg m^2) with :math:`k_d = 5` N m s/rad at T = 2 ms has
:math:`a = 10`.

**What is checked.** :func:`gain_margins` builds that loop exactly, linearised at a
configuration: the robot's mass matrix, its joint damping :math:`D` (integrated implicitly,
as MuJoCo's Euler and implicit integrators do, which moves a joint's bound to
:math:`k_d < 2m/T + d`), the plant steps within one control period with the torque held,
and the task's :math:`J^T K_p J`, :math:`J^T K_d J`. The loop is stable when the spectral
radius of its one-period map is at most 1 (directions the task does not control stay at
1). The **margin** is 1 / (the largest factor by which both gains could be multiplied
with the loop still stable): below 1 stable. ``kd_max`` is the largest stable
:math:`k_d` with the task's :math:`k_p` (a multiple of :math:`K_d` for matrix gains).
Each task is first checked on its own (unprojected: the task alone on the robot), at the
robot's ``q0`` and at random configurations inside the joint limits, then the stack
combined (below). The acceleration-level gains of the ``dynamics`` formulation act on
:math:`\ddot x = a^*` (the model cancels the inertia): margin
:math:`(2 T k^a_d + T^2 k^a_p) / 4`.

**The combined stack** (:func:`check_controller_gains`). The tasks act on the joints
together, so each being stable alone is not enough: three posture tasks on the same joints,
free of each other, each at 0.45 of its bound, are 1.35 times the bound. At an equilibrium
(every task error zero) the torque of eq. 5, linearised in the state, is
:math:`\tau = -K_q\,\delta q - K_v\,\dot q` with

.. math::  K_q = \sum_i P_i J_i^T K_{p,i} J_i, \qquad K_v = \sum_i P_i J_i^T K_{d,i} J_i

(the projectors :math:`P_i(\alpha)` at the configuration: a removed task adds nothing, a
task strictly below another nothing along the other's rows, free tasks on the same joints
add up). The sampled loop above (:math:`M(q)`, :math:`D`, the plant steps of one control
period) with these sums must have a spectral radius of at most 1. The ``dynamics``
formulation commands :math:`\ddot q = \sum_i P_i G_i a^*_i`, :math:`G_i` its own map of a
task's desired acceleration (:math:`J_i^+` away from singularities; with ``task_damping``
:math:`\lambda^2`, :math:`(f_i J_i^T W_i J_i + \epsilon s N_i + \lambda^2 I)^{-1} f_i
J_i^T W_i` with the task's weight :math:`W_i` and priority factor :math:`f_i`), checked as
:math:`K^a_q = \sum_i P_i G_i K^a_{p,i} J_i` (and :math:`K^a_v`) on :math:`\ddot q` held
over :math:`T`. It is checked at ``q0`` and, once a cycle ran, at the last cycle's
configuration, for the matrix the schedule holds at the stack's clock and at the start,
middle and end of every transition still to come. Unconstrained, the wrench law does not
depend on the weights (:math:`w = w^*`) nor, without task damping, does the ``dynamics``
one (a scalar weight cancels in :math:`J^+`): only there can a weight change the verdict.
Not modelled: limits that bind (a saturated torque opens the loop), a floating base's
contacts (the free-floating mass matrix and the tasks' priorities are used: a contact only
takes mobility away) and its ``dynamics`` map (the arm's is used). The QP's options set
after its gains are checked at construction (``task_damping``, ``singularity_band``...)
are taken at their defaults there (no task damping: the full map, the larger).

**Checked as they act.** :meth:`~gproj_qp.controllers.base.Controller.check_gains`, at
construction, registers the controller with its stack and tasks (weak references). From
then on every change of a gain (``task.kd = ...``, :meth:`~gproj_qp.tasks.base.Task.set_gains`),
a weight or a priority (``set_priority``, ``transition_to``, ``swap``, ``set_soft``,
``remove``, ``insert``) is checked against every controller using it before it is made; a
change that makes the combined loop unstable, or more unstable than it was, is refused
(:class:`~gproj_qp.errors.GainError` naming the largest stable value: the changed gain with
the others kept, or the common factor on every gain under the new priority) and nothing is
assigned: the task's revision and the change count (:mod:`gproj_qp.changes`) do not move,
so a compiled cycle never sees it. ``check_gains="warn"`` logs it and makes it; ``"off"``
skips. A new matrix weight is refused, whatever the mode, by a controller whose compiled
cycle runs (the core takes scalar weights; a new scalar weight reaches it). A controller
dropped is forgotten (a
weak reference); each task alone and the random
configurations are checked at construction only. A change costs one projector and one
eigenvalue problem of the 2n x 2n loop per matrix and configuration, never a cycle:
0.4 ms for the LWR's three-task stack and its 8 matrices at ``q0`` (0.9 ms with the last
cycle's configuration), 1.6 ms on the G1; a refusal, with its bisection for the largest
stable value, about 1 ms.

**Gains scaled to the robot** (:func:`auto_gains`, ``gains="auto"`` on a task or in a
scenario): the task-space inertia :math:`\Lambda = A^{-1}` at ``q0`` gives
:math:`K_p = \omega^2 \Lambda`, :math:`K_d = 2 \zeta \omega \Lambda` (a critically damped
task of natural frequency :math:`\omega` at ``q0``, whatever the links weigh) and
:math:`k^a_p = \omega^2`, :math:`k^a_d = 2 \zeta \omega` for the ``dynamics`` formulation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ._lazy import mujoco
from .errors import GainError, InputError
from .tasks.base import Gain
from .validation import as_float, as_vector

if TYPE_CHECKING:
    from .robot import Robot
    from .stack import TaskStack
    from .tasks.base import Task

__all__ = [
    "CHECK_GAINS_MODES",
    "AutoGains",
    "GainMargin",
    "StableGain",
    "StackMargin",
    "auto_gains",
    "check_controller_gains",
    "check_stack_gains",
    "gain_margins",
    "stable_gain_table",
    "vet_schedule_change",
    "vet_task_change",
]

logger = logging.getLogger(__name__)

#: ``check_gains`` option of the controllers: raise, log a warning, or skip.
CHECK_GAINS_MODES = ("error", "warn", "off")
#: Margin above which a warning is given even in "error" mode (within a factor 2 of the bound).
WARN_MARGIN = 0.5
#: Random configurations checked besides ``q0``.
DEFAULT_CONFIGURATIONS = 16


@dataclass(frozen=True)
class GainMargin:
    """The stability margin of one task's gains in the sampled loop (see the module)."""

    task: str
    level: str  #: "torque" (kp, kd) or "acceleration" (accel_kp, accel_kd)
    margin: float  #: < 1 stable, >= 1 unstable (at the worst configuration checked)
    at_home: float  #: the margin at q0
    kd_max: float  #: largest stable kd with the task's kp (a multiple of its kd for matrices)
    kd: float  #: largest eigenvalue of kd (or accel_kd)
    kp: float  #: largest eigenvalue of kp (or accel_kp)
    dt: float  #: control period [s]
    worst_q: tuple[float, ...]  #: the configuration of the largest margin [rad]

    @property
    def stable(self) -> bool:
        return self.margin < 1.0

    def sentence(self) -> str:
        names = ("kp", "kd") if self.level == "torque" else ("accel_kp", "accel_kd")
        if self.at_home >= self.margin:
            worst = f"margin {self.margin:.3g} at q0, stable below 1"
        else:
            worst = (
                f"margin {self.at_home:.3g} at q0 and up to {self.margin:.3g} inside the joint limits, stable below 1"
            )
        verdict = "unstable" if self.at_home >= 1.0 else ("stable" if self.stable else "stable at q0 only")
        kd_max = (
            f"the largest stable {names[1]} with this {names[0]} is {self.kd_max:.4g}"
            if self.kd_max > 0.0
            else f"{names[0]} alone is too stiff for this period (no {names[1]} makes it stable)"
        )
        return (
            f"task {self.task!r}: {names[0]} = {self.kp:.4g}, {names[1]} = {self.kd:.4g} at a control period of "
            f"{self.dt * 1e3:g} ms are {verdict} ({worst}); {kd_max}"
        )


def _configurations(robot: Robot, configurations: int, seed: int, q0: Any) -> list[np.ndarray]:
    """q0 first, then random joint positions inside the limits (a floating base keeps q0's pose)."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.q_min), robot.q_min, -np.pi)
    hi = np.where(np.isfinite(robot.q_max), robot.q_max, np.pi)
    home = np.array(robot.q0 if q0 is None else as_vector(q0, robot.nq, "q0 [rad]"), dtype=float)
    out = [home]
    for _ in range(int(configurations)):
        q = home.copy()
        q[robot.joint_q_index] = lo + (hi - lo) * rng.random(robot.n_joints)
        out.append(q)
    return out


def _sym(M: np.ndarray) -> np.ndarray:
    return np.triu(M) + np.triu(M, 1).T  # Pinocchio fills the upper triangle


class _Loop:
    """The linearised sampled loop at one configuration: ``k`` plant steps of ``h`` [s]
    with the torque held, joint damping ``D`` integrated implicitly (MuJoCo's Euler and
    implicit integrators) or not. ``x = (dq_pos, v)``; one control period maps
    ``x -> Ak x + G tau`` with ``tau = -K x``."""

    TOL = 1e-6  #: |z| above 1 + TOL is a growing mode (uncontrolled directions sit at 1)

    def __init__(self, M: np.ndarray, D: np.ndarray, h: float, k: int, implicit: bool) -> None:
        n = M.shape[0]
        Minv = np.linalg.inv(M + h * np.diag(D)) if implicit else np.linalg.inv(M)
        Av = np.eye(n) - h * Minv @ np.diag(D)
        A = np.block([[np.eye(n), h * Av], [np.zeros((n, n)), Av]])
        B = np.vstack([h * h * Minv, h * Minv])
        Ak = np.eye(2 * n)
        G = np.zeros((2 * n, n))
        for _ in range(k):
            G = A @ G + B
            Ak = A @ Ak
        self.n, self.Ak, self.G = n, Ak, G

    def radius(self, Kq: np.ndarray, Kv: np.ndarray) -> float:
        Phi = self.Ak - self.G @ np.hstack([Kq, Kv])
        return float(np.abs(np.linalg.eigvals(Phi)).max())

    def stable(self, Kq: np.ndarray, Kv: np.ndarray) -> bool:
        return self.radius(Kq, Kv) <= 1.0 + self.TOL


def _largest_stable_scale(stable: Any, *, iterations: int = 24) -> float:
    """sup {s : stable(s)} for a property that holds for small s (bisection in log s)."""
    lo, hi = 0.0, 1.0
    if stable(1.0):
        while stable(hi) and hi < 1e12:
            lo, hi = hi, 4.0 * hi
        if hi >= 1e12:
            return float("inf")
    else:
        while not stable(hi) and hi > 1e-12:
            lo, hi = 0.0, hi / 4.0
            if stable(hi):
                lo, hi = hi, 4.0 * hi
                break
        if lo == 0.0:
            return 0.0
    for _ in range(iterations):
        mid = np.sqrt(lo * hi) if lo > 0.0 else 0.5 * hi
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _loops(robot: Robot, dt: float, qs: list[np.ndarray]) -> tuple[list[_Loop], list[Any]]:
    m = robot.mj_model
    h = robot.dt
    k = max(1, round(dt / h))
    if abs(k * h - dt) > 1e-9 * dt:
        h, k = dt, 1
    implicit = int(m.opt.integrator) != int(mujoco.mjtIntegrator.mjINT_RK4)
    loops, states = [], []
    for q in qs:
        st = robot.state(q)
        D = np.zeros(robot.nv)
        D[robot.joint_v_index] = robot.damping
        loops.append(_Loop(_sym(st.mass_matrix), D, h, k, implicit))
        states.append(st)
    return loops, states


def _margin_of(loops: list[_Loop], Js: list[np.ndarray], kp: np.ndarray, kd: np.ndarray) -> tuple[list[float], float]:
    """Per loop, 1 / (the largest scale of (kp, kd) that keeps it stable); and the
    largest stable multiple of |kd| with kp kept, over all loops."""
    margins = []
    for loop, J in zip(loops, Js):
        Kq, Kv = J.T @ kp @ J, J.T @ kd @ J
        s = _largest_stable_scale(lambda x, Kq=Kq, Kv=Kv, loop=loop: loop.stable(x * Kq, x * Kv))
        margins.append(1.0 / s if s > 0.0 else float("inf"))
    kd_norm = float(np.linalg.eigvalsh(kd).max())
    unit = kd / kd_norm if kd_norm > 0.0 else np.eye(kd.shape[0])
    pairs = [(J.T @ kp @ J, J.T @ unit @ J, loop) for loop, J in zip(loops, Js)]
    kd_max = _largest_stable_scale(lambda x: all(loop.stable(Kq, x * Kv) for Kq, Kv, loop in pairs))
    return margins, kd_max


def gain_margins(
    robot: Robot,
    tasks: list[Task],
    dt: float,
    *,
    level: str = "torque",
    configurations: int = DEFAULT_CONFIGURATIONS,
    seed: int = 0,
    q0: Any = None,
) -> list[GainMargin]:
    """Stability margins of the tasks' gains at the control period ``dt`` [s], from the
    spectral radius of the linearised sampled loop (see the module).

    ``level``: ``"torque"`` (kp, kd: analytical and ``wrench``, on the robot's mass matrix
    and joint damping) or ``"acceleration"`` (accel_kp, accel_kd: ``dynamics``, on
    ``ddx = a*``)."""
    dt = as_float(dt, "control period dt [s]", low=0.0, low_open=True)
    if level not in ("torque", "acceleration"):
        raise InputError(f"level must be 'torque' or 'acceleration', got {level!r}")
    out = []
    loops: list[_Loop] = []
    states: list[Any] = []
    qs: list[np.ndarray] = []
    for task in tasks:
        if level == "acceleration" and (task.accel_kp is None or task.accel_kd is None):
            continue
        key = (id(robot), float(dt), level, int(configurations), int(seed), None if q0 is None else tuple(q0))
        cache = task.__dict__.setdefault("_gain_margin_cache", {})
        hit = cache.get(key)
        if hit is not None and hit[0] == task._rev:
            out.append(hit[1])
            continue
        if level == "torque":
            if not loops:
                qs = _configurations(robot, configurations, seed, q0)
                loops, states = _loops(robot, dt, qs)
            kp, kd = task.kp.matrix, task.kd.matrix
            Js = [task.compute(st, 0.0).jacobian for st in states]
            task_loops, task_qs = loops, qs
        else:
            kp, kd = task.accel_kp.matrix, task.accel_kd.matrix  # type: ignore[union-attr]
            task_loops = [_Loop(np.eye(task.dim), np.zeros(task.dim), dt, 1, False)]
            Js = [np.eye(task.dim)]
            task_qs = [np.array(robot.q0 if q0 is None else q0, dtype=float)]
        margins, kd_max = _margin_of(task_loops, Js, kp, kd)
        worst = int(np.argmax(margins))
        gm = GainMargin(
            task=task.name,
            level=level,
            margin=float(margins[worst]),
            at_home=float(margins[0]),
            kd_max=float(kd_max),
            kd=float(np.linalg.eigvalsh(kd).max()),
            kp=float(np.linalg.eigvalsh(kp).max()),
            dt=dt,
            worst_q=tuple(float(x) for x in task_qs[worst]),
        )
        cache[key] = (task._rev, gm)
        out.append(gm)
    return out


def check_stack_gains(
    robot: Robot, stack: TaskStack, dt: float, *, levels: tuple[str, ...], mode: str = "error"
) -> list[GainMargin]:
    """Check every task of a stack (see :func:`gain_margins`): ``mode="error"`` raises
    :class:`~gproj_qp.errors.GainError` on a gain unstable at the robot's ``q0`` (where the
    run starts), ``"warn"`` logs it, ``"off"`` checks nothing. A gain stable at ``q0`` but
    unstable elsewhere inside the joint limits, or within a factor 2 of the bound, is
    logged as a warning."""
    if mode not in CHECK_GAINS_MODES:
        from .errors import UnknownNameError

        raise UnknownNameError(mode, CHECK_GAINS_MODES, what="check_gains mode")
    if mode == "off":
        return []
    margins: list[GainMargin] = []
    for level in levels:
        margins += gain_margins(robot, list(stack.tasks), dt, level=level)
    bad = [m for m in margins if m.at_home >= 1.0]
    for m in margins:
        if m.at_home >= 1.0:
            continue
        if m.margin >= 1.0:
            logger.warning("%s", m.sentence())
        elif m.margin >= WARN_MARGIN:
            logger.warning("%s (within a factor 2 of the bound)", m.sentence())
    if bad:
        text = "; ".join(m.sentence() for m in bad)
        if mode == "error":
            raise GainError(
                f"{text}. Lower the gain, raise the control rate, use gains='auto' on the task, "
                "or pass check_gains='warn' to run anyway"
            )
        for m in bad:
            logger.warning("%s", m.sentence())
    return margins


@dataclass(frozen=True)
class AutoGains:
    """Gains scaled to the robot at one configuration (see the module)."""

    kp: np.ndarray  #: omega^2 Lambda (N/m, N m/rad; task units)
    kd: np.ndarray  #: 2 zeta omega Lambda
    accel_kp: float  #: omega^2 [1/s^2]
    accel_kd: float  #: 2 zeta omega [1/s]
    inertia: np.ndarray  #: the task-space inertia Lambda used
    bandwidth: float  #: omega [rad/s]
    damping_ratio: float  #: zeta


def auto_gains(
    robot: Robot, task: Task, *, bandwidth: float | None = None, damping_ratio: float = 1.0, q: Any = None
) -> AutoGains:
    """Gains of ``task`` that make it a critically damped (``damping_ratio`` 1) system of
    natural frequency ``bandwidth`` [rad/s] at the configuration ``q`` (default ``q0``):
    ``kp = w^2 Lambda``, ``kd = 2 zeta w Lambda`` with the task-space inertia
    ``Lambda = (J M^-1 J^T)^-1``. Directions a frame task barely moves at ``q`` (an elbow
    point on its sphere about the shoulder, a stretched arm) would get an unbounded inertia:
    the mobility is floored at the task's ``auto_mobility_floor`` (5 % of its largest value
    for frames; none for a posture, whose mass matrix is always invertible), so that no
    direction is more than 20 times stiffer than the most mobile one (those directions
    respond more slowly than ``bandwidth``). Default bandwidth: the task type's (posture
    3 rad/s, frames 10 rad/s)."""
    w = as_float(
        bandwidth if bandwidth is not None else task.default_bandwidth, f"task {task.name!r}: bandwidth [rad/s]",
        low=0.0, low_open=True,
    )  # fmt: skip
    z = as_float(damping_ratio, f"task {task.name!r}: damping_ratio", low=0.0, low_open=True, high=10.0)
    state = robot.state(robot.q0 if q is None else as_vector(q, robot.nq, "q [rad]"))
    Minv = np.linalg.inv(_sym(state.mass_matrix))
    J = task.compute(state, 0.0).jacobian
    A = J @ Minv @ J.T
    A = 0.5 * (A + A.T)
    # rows of different units (a pose task's m and rad) are floored each against its own
    # group: A is scaled by each group's mean mobility first (the floor of a mixed A, relative
    # to its largest eigenvalue, an angular one in rad/s^2 per N m, flattened a foot's linear
    # mobilities, in m/s^2 per N, to that scale: its position gains came out 6 to 45 times too
    # low, and a swing foot under the wrench formulation hung 3 cm above its target)
    d = np.ones(A.shape[0])
    groups = task.unit_groups or (A.shape[0],)
    r = 0
    for size in groups:
        d[r : r + size] = max(float(np.trace(A[r : r + size, r : r + size])) / size, 0.0)
        r += size
    if d.max() <= 0.0:
        raise GainError(f"task {task.name!r} cannot move at this configuration (J = 0): no gains to scale")
    d = np.where(d > 0.0, d, d.max())  # a group that cannot move: floored on the others' scale
    sc = 1.0 / np.sqrt(d)
    ev, V = np.linalg.eigh((A * sc[:, None]) * sc[None, :])
    ev = np.clip(ev, ev.max() * max(float(task.auto_mobility_floor), 1e-9), None)
    Lam = ((V / ev) @ V.T) * sc[:, None] * sc[None, :]
    Lam = 0.5 * (Lam + Lam.T)
    return AutoGains(w * w * Lam, 2.0 * z * w * Lam, w * w, 2.0 * z * w, Lam, w, z)


@dataclass(frozen=True)
class StableGain:
    """The largest stable damping of one joint or frame at a control period (kp -> 0)."""

    what: str  #: "joint j7" or "frame ee (position)"
    kd_max: float  #: [N m s/rad] or [N s/m], the worst over the configurations checked
    kd_max_home: float  #: the same at q0
    unit: str


def stable_gain_table(
    robot: Robot, dt: float | None = None, *, frames: list[str] | None = None, configurations: int = 8
) -> list[StableGain]:
    """The largest stable kd of a one-joint posture task on each joint and of a position
    task on each frame (default: the sites, else the leaf bodies), with a vanishing kp, at
    the control period ``dt`` [s] (default the plant step): what ``gproj-qp check-robot``
    prints. The loop of the whole robot is checked (the other joints free)."""
    from .tasks import PositionTask, PostureTask

    dt = robot.dt if dt is None else dt
    if frames is None:
        frames = list(robot.site_names)
        if not frames:
            m = robot.mj_model
            parents = {int(m.body_parentid[b]) for b in range(1, m.nbody)}
            frames = [
                m.body(b).name
                for b in range(1, m.nbody)
                if b not in parents
                and m.body(b).name in robot.frame_names
                and robot.frame(m.body(b).name).parent_joint != "universe"  # moves with a joint
            ]
    tasks: list[Task] = [PostureTask(f"joint {j}", robot, joints=[j], kp=1e-9, kd=1.0) for j in robot.joint_names]
    tasks += [PositionTask(f"frame {f} (position)", robot, f, [0.0, 0.0, 0.0], kp=1e-9, kd=1.0) for f in frames]
    rows = []
    for task in tasks:
        worst = gain_margins(robot, [task], dt, configurations=configurations)[0]
        home = gain_margins(robot, [task], dt, configurations=0)[0]
        unit = "N m s/rad" if task.name.startswith("joint") else "N s/m"
        rows.append(StableGain(task.name, worst.kd_max, home.kd_max, unit))
    return rows


# ---------------------------------------------------------------------------- the combined stack
#: Where in a transition still to come the combined check samples the priority matrix.
TRANSITION_SAMPLES = (0.0, 0.5, 1.0)
_ATTRS = ("kp", "kd", "accel_kp", "accel_kd", "weight")
_UNITS = {"kp": "", "kd": "", "accel_kp": " 1/s^2", "accel_kd": " 1/s", "weight": ""}


@dataclass(frozen=True)
class StackMargin:
    """The combined stack's sampled loop at one configuration and one priority matrix (see
    the module): every task's stiffness and damping summed through its projector."""

    level: str  #: "torque" (kp, kd) or "acceleration" (accel_kp, accel_kd)
    radius: float  #: spectral radius of the one-period map: stable at most 1
    where: str  #: "q0" or "the last cycle's configuration"
    t: float  #: the time [s] of the priority matrix checked
    priority: str  #: which matrix of the schedule (its description)
    joint: str  #: the joint the fastest-growing mode moves most ('' when stable)
    dt: float  #: control period [s]
    q: tuple[float, ...]  #: the configuration [rad]
    scale: float = float("nan")  #: largest stable common factor of every task's gains (nan: not computed)

    @property
    def stable(self) -> bool:
        return self.radius <= 1.0 + _Loop.TOL

    @property
    def margin(self) -> float:
        """1 / :attr:`scale` (< 1 stable), nan when not computed."""
        return 1.0 / self.scale if self.scale > 0.0 else (float("inf") if self.scale == 0.0 else float("nan"))

    def sentence(self) -> str:
        names = "kp, kd" if self.level == "torque" else "accel_kp, accel_kd"
        state = (
            "stable"
            if self.stable
            else f"unstable (spectral radius {self.radius:.4g} > 1, growing on joint {self.joint})"
        )
        text = (
            f"the stack's {names} summed over its tasks at a control period of {self.dt * 1e3:g} ms are {state} "
            f"at {self.where}, priority {self.priority}"
        )
        if self.scale == self.scale:
            text += f"; every task's {names} scaled by {self.scale:.4g} at most would be stable"
        return text


def _schedule_samples(schedule: Any, t_from: float) -> list[tuple[float, str, np.ndarray]]:
    """``(t, label, alpha)``: the matrix held at ``t_from`` and at the start, middle and end
    of every transition that ends after it (each distinct matrix once)."""
    from .priority import PriorityMatrix

    out: list[tuple[float, str, np.ndarray]] = []
    seen: set[bytes] = set()

    def add(t: float, label: str) -> None:
        A = np.array(schedule.values_at(t), dtype=float)
        key = A.tobytes()
        if key not in seen:
            seen.add(key)
            out.append((t, label, A))

    names = schedule.names
    add(t_from, f"{PriorityMatrix(names, schedule.values_at(t_from)).describe()!r} (t = {t_from:g} s)")
    for tr in schedule.transitions:
        if tr.t2 <= t_from:
            continue
        for s in TRANSITION_SAMPLES:
            t = tr.t1 + s * (tr.t2 - tr.t1)
            if t >= t_from:
                where = {0.0: "start", 0.5: "middle", 1.0: "end"}.get(s, f"{s:g}")
                add(t, f"at the {where} of {tr.label or 'a transition'!r} (t = {t:g} s)")
    return out


class _Config:
    """One configuration of the combined check: its torque-level loop and every task's J."""

    __slots__ = ("J", "loop", "q", "where")

    def __init__(self, robot: Robot, ctrl: Any, q: np.ndarray, where: str) -> None:
        self.q = np.array(q, dtype=float)
        self.where = where
        (self.loop,), (st,) = _loops(robot, ctrl.control_dt, [self.q])
        t = ctrl.stack.clock or 0.0
        self.J = [np.array(task.compute(st, t).jacobian, dtype=float) for task in ctrl.stack.tasks]


class _Guard:
    """A controller's combined check (built by :func:`check_controller_gains`): the
    configuration ``q0``'s loop and Jacobians, a projector of the controller's own settings,
    the projectors of the matrices seen at ``q0``. No reference to the controller (it is
    passed in): dropping the controller frees it."""

    def __init__(self, ctrl: Any) -> None:
        from .projector import StackProjector

        p = ctrl.projector
        self.tasks = ctrl.stack.tasks
        self.robot = ctrl.robot
        self.dt = ctrl.control_dt
        self.projector = StackProjector(
            ctrl.stack.block_sizes, ctrl.nv, rtol=p.rtol, zero_tol=p.zero_tol, singular_band=p.singular_band,
            backend="numpy" if ctrl.kernels == "numpy" else "auto",
        )  # fmt: skip
        self.home = _Config(ctrl.robot, ctrl, ctrl.robot.q0, "q0")
        self._P: dict[tuple[int, bytes], np.ndarray] = {}
        self._accel_loop = _Loop(np.eye(ctrl.nv), np.zeros(ctrl.nv), ctrl.control_dt, 1, False)
        self._nullspaces: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def valid_for(self, ctrl: Any) -> bool:
        """Whether the stack, robot and period are still those it was built for."""
        return (
            self.robot is ctrl.robot
            and self.dt == ctrl.control_dt
            and len(self.tasks) == len(ctrl.stack)
            and all(a is b for a, b in zip(self.tasks, ctrl.stack.tasks))
        )

    def projectors(self, cfg: _Config, alpha: np.ndarray) -> np.ndarray:
        key = (id(cfg), alpha.tobytes())
        P = self._P.get(key) if cfg is self.home else None
        if P is None:
            P = self.projector.compute_unchecked(np.ascontiguousarray(np.vstack(cfg.J)), alpha)
            if cfg is self.home:
                if len(self._P) > 256:
                    self._P.clear()
                self._P[key] = P
        return P

    def _block_terms(self, cfg: _Config) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each task's null space and block SVD at ``cfg`` (the dynamics formulation's map)."""
        hit = self._nullspaces.get(id(cfg))
        if hit is None or cfg is not self.home:
            J = np.ascontiguousarray(np.vstack(cfg.J))
            S, V = self.projector.block_svd(J)
            hit = (self.projector.block_nullspaces(J), S, V)
            if cfg is self.home:
                self._nullspaces[id(cfg)] = hit
        return hit

    def accel_map(self, ctrl: Any, cfg: _Config, i: int, weight: Gain, factor: float) -> np.ndarray:
        """``G_i`` (n x m): the dynamics formulation's joint acceleration of task ``i`` per unit
        of its desired acceleration, ``(f J^T W J + eps s N + band + lambda^2 I)^-1 f J^T W``
        (:meth:`~gproj_qp.controllers.qp_controller.QPController._task_hessians`, unconstrained)."""
        J = cfg.J[i]
        m, n = J.shape
        N, S, V = self._block_terms(cfg)
        JW = J.T * (factor * weight.value) if weight.is_scalar else J.T @ (factor * weight.matrix)
        H = JW @ J
        scale = max(float(np.trace(H)) / m, 1e-12)
        H = H + float(getattr(ctrl, "nullspace_regularisation", 1.0)) * scale * N[i]
        band = float(getattr(ctrl, "singularity_band", 0.1))  # (the QP's defaults while it is being built)
        sl = ctrl._rows[i]
        s_b, V_b = S[sl], V[sl]
        if band > 0.0 and s_b.size:
            eps = band * float(np.max(s_b))
            near = (s_b > 0.0) & (s_b < eps)
            if np.any(near):
                w_i = factor * (weight.value if weight.is_scalar else float(np.trace(weight.matrix)) / m)
                H = H + (V_b[near].T * ((eps * eps - s_b[near] ** 2) * w_i)) @ V_b[near]
        lam2 = float(getattr(ctrl, "task_damping", 0.0))
        if lam2:
            H = H + lam2 * np.eye(n)
        return np.linalg.solve(H, JW)


def _factors(ctrl: Any, alpha: np.ndarray) -> np.ndarray:
    """The QP's priority weight factors (they change the dynamics map only with task damping)."""
    from .projector import hierarchy_rank

    ratio = float(getattr(ctrl, "priority_weight_ratio", 1.0))
    r = hierarchy_rank(alpha)
    expo = np.clip((r - r.max()) / 2.0, -4.0, 0.0)
    return np.asarray(ratio ** (expo - expo.min()), dtype=float)


def _gains_of(task: Task, new: dict[str, Any] | None) -> dict[str, Any]:
    d = {a: getattr(task, a) for a in _ATTRS}
    if new:
        d.update(new)
    return d


def _terms(
    ctrl: Any, guard: _Guard, level: str, cfg: _Config, alpha: np.ndarray, gains: list[dict[str, Any]]
) -> tuple[np.ndarray, np.ndarray]:
    """Every task's projected stiffness and damping in joint space at ``cfg`` under ``alpha``:
    ``(nt, n, n)`` each, ``P_i J_i^T K_i J_i`` (torque) or ``P_i G_i K^a_i J_i`` (acceleration)."""
    P = guard.projectors(cfg, alpha)
    nt, n = len(gains), ctrl.nv
    Cq, Cv = np.zeros((nt, n, n)), np.zeros((nt, n, n))
    damped = level == "acceleration" and float(getattr(ctrl, "task_damping", 0.0)) != 0.0
    f = _factors(ctrl, alpha) if damped else None
    for i, gi in enumerate(gains):
        if alpha[i, i] >= 1.0:
            continue  # removed: P_i = 0
        J = cfg.J[i]
        if level == "torque":
            kp, kd = gi["kp"], gi["kd"]
            L = P[i] @ J.T
        else:
            kp, kd = gi["accel_kp"], gi["accel_kd"]
            if kp is None or kd is None:
                continue  # the dynamics formulation refuses such a task anyway
            L = P[i] @ guard.accel_map(ctrl, cfg, i, gi["weight"], 1.0 if f is None else float(f[i]))
        Cq[i] = L @ (kp.matrix @ J)
        Cv[i] = L @ (kd.matrix @ J)
    return Cq, Cv


def _loop_of(guard: _Guard, level: str, cfg: _Config) -> _Loop:
    return cfg.loop if level == "torque" else guard._accel_loop


def _growing_joint(ctrl: Any, loop: _Loop, Kq: np.ndarray, Kv: np.ndarray) -> str:
    """The joint the fastest-growing mode of the loop moves most."""
    Phi = loop.Ak - loop.G @ np.hstack([Kq, Kv])
    z, X = np.linalg.eig(Phi)
    x = X[:, int(np.argmax(np.abs(z)))]
    n = loop.n
    amp = np.abs(x[:n]) + np.abs(x[n:])
    robot = ctrl.robot
    idx = np.asarray(robot.joint_v_index)
    if idx.size:
        return str(robot.joint_names[int(np.argmax(amp[idx]))])
    return str(int(np.argmax(amp)))


@dataclass
class _Item:
    level: str
    cfg: _Config
    t: float
    label: str
    alpha: np.ndarray
    Cq: np.ndarray
    Cv: np.ndarray
    radius: float


def _items(
    ctrl: Any,
    guard: _Guard,
    gains: list[dict[str, Any]],
    schedule: Any,
    configs: list[_Config],
) -> list[_Item]:
    t_from = ctrl.stack.clock or 0.0
    samples = _schedule_samples(schedule, t_from)
    out = []
    for level in ctrl.gain_levels:
        for cfg in configs:
            loop = _loop_of(guard, level, cfg)
            for t, label, alpha in samples:
                Cq, Cv = _terms(ctrl, guard, level, cfg, alpha, gains)
                out.append(_Item(level, cfg, t, label, alpha, Cq, Cv, loop.radius(Cq.sum(0), Cv.sum(0))))
    return out


def _configs(ctrl: Any, guard: _Guard) -> list[_Config]:
    """``q0`` and, once a cycle ran, the last cycle's configuration."""
    out = [guard.home]
    if ctrl.cycles > 0:
        q = np.array(ctrl.cycle_state().q, dtype=float)
        if np.all(np.isfinite(q)) and not np.allclose(q, guard.home.q, rtol=0.0, atol=1e-9):
            out.append(_Config(ctrl.robot, ctrl, q, "the last cycle's configuration"))
    return out


def _largest_common_scale(
    guard: _Guard, items: list[_Item], which: list[int] | None = None, attrs: tuple[str, ...] = ("q", "v")
) -> float:
    """The largest factor on the stiffness (``"q"`` in ``attrs``) and damping (``"v"``) of the
    tasks ``which`` (default all) with every item stable."""

    def stable(x: float) -> bool:
        for it in items:
            Cq, Cv = it.Cq, it.Cv
            if which is None:
                Kq = x * Cq.sum(0) if "q" in attrs else Cq.sum(0)
                Kv = x * Cv.sum(0) if "v" in attrs else Cv.sum(0)
            else:
                sq = np.ones(len(Cq))
                sv = np.ones(len(Cv))
                if "q" in attrs:
                    sq[which] = x
                if "v" in attrs:
                    sv[which] = x
                Kq = np.tensordot(sq, Cq, 1)
                Kv = np.tensordot(sv, Cv, 1)
            if not _loop_of(guard, it.level, it.cfg).stable(Kq, Kv):
                return False
        return True

    return _largest_stable_scale(stable)


def _margin_of_item(ctrl: Any, guard: _Guard, it: _Item, scale: float = float("nan")) -> StackMargin:
    loop = _loop_of(guard, it.level, it.cfg)
    Kq, Kv = it.Cq.sum(0), it.Cv.sum(0)
    joint = "" if it.radius <= 1.0 + _Loop.TOL else _growing_joint(ctrl, loop, Kq, Kv)
    return StackMargin(
        level=it.level, radius=it.radius, where=it.cfg.where, t=it.t, priority=it.label, joint=joint,
        dt=ctrl.control_dt, q=tuple(float(x) for x in it.cfg.q), scale=float(scale),
    )  # fmt: skip


def _guard_of(ctrl: Any) -> _Guard:
    guard = ctrl.__dict__.get("_gain_guard")
    if guard is None or not guard.valid_for(ctrl):
        guard = ctrl._gain_guard = _Guard(ctrl)
    return guard


def watch(ctrl: Any) -> None:
    """Register ``ctrl`` with its stack and every task of it (weak references): their gain,
    weight and priority changes are then checked against it before they are made."""
    import weakref

    for obj in (ctrl.stack, *ctrl.stack.tasks):
        ws = obj.__dict__.get("_watchers")
        if ws is None:
            ws = obj._watchers = weakref.WeakSet()
        ws.add(ctrl)


def check_controller_gains(ctrl: Any, mode: str) -> tuple[list[GainMargin], list[StackMargin]]:
    """What :meth:`~gproj_qp.controllers.base.Controller.check_gains` runs: each task alone
    (:func:`check_stack_gains`), then the combined stack at ``q0`` (the last cycle's
    configuration too once a cycle ran) for every priority matrix the schedule holds from
    the stack's clock on (an unstable one: :class:`~gproj_qp.errors.GainError` in ``"error"``
    mode, a warning in ``"warn"``). Registers the controller with the stack and its tasks
    (:func:`watch`) so that later changes are checked (:func:`vet_task_change`,
    :func:`vet_schedule_change`). Returns the per-task margins and the combined stack's worst margin per level."""
    margins = check_stack_gains(ctrl.robot, ctrl.stack, ctrl.control_dt, levels=ctrl.gain_levels, mode=mode)
    watch(ctrl)
    if mode == "off":
        return margins, []
    guard = _guard_of(ctrl)
    gains = [_gains_of(t, None) for t in ctrl.stack.tasks]
    items = _items(ctrl, guard, gains, ctrl.stack.schedule, _configs(ctrl, guard))
    bad = [it for it in items if it.radius > 1.0 + _Loop.TOL]
    worst: list[StackMargin] = []
    for level in ctrl.gain_levels:
        mine = [it for it in items if it.level == level]
        if mine:
            it = max(mine, key=lambda x: x.radius)
            worst.append(_margin_of_item(ctrl, guard, it, _largest_common_scale(guard, mine)))
    if bad:
        text = "; ".join(m.sentence() for m in worst if not m.stable)
        alone = ", ".join(f"{m.task!r} {m.at_home:.3g}" for m in margins)
        text += f" (each task alone: margin {alone} at q0)"
        if mode == "error":
            raise GainError(
                f"{text}. The tasks' stiffness and damping add up on the joints they share: lower their gains, "
                "raise the control rate, or pass check_gains='warn' to run anyway"
            )
        logger.warning("%s", text)
    return margins, worst


def _watchers_of(obj: Any) -> list[Any]:
    """The live controllers registered with ``obj`` (a task or a stack)."""
    ws = obj.__dict__.get("_watchers")
    return list(ws) if ws else []


def _value_text(attr: str, g: Any) -> str:
    return "None" if g is None else f"{g!r}{_UNITS[attr]}"


def vet_task_change(task: Task, new: dict[str, Any]) -> None:
    """Check a change of ``task``'s gains or weight (``new``: attribute -> validated new value)
    against every controller that uses it, before it is made: a change that makes the
    combined stack unstable (or more unstable than it was) at ``q0`` or at the last cycle's
    configuration, under any priority matrix still to come, raises
    :class:`~gproj_qp.errors.GainError` with the largest stable value (a controller's
    ``check_gains="warn"``: logged instead; ``"off"``: not checked). The task is then left as
    it was."""
    errors: list[str] = []
    warnings: list[str] = []
    for ctrl in _watchers_of(task):
        if not any(t is task for t in ctrl.stack.tasks):
            continue
        k = next(i for i, t in enumerate(ctrl.stack.tasks) if t is task)
        same = "weight" in new and np.array_equal(new["weight"].matrix, task.weight.matrix)
        matrix = "weight" in new and not same and not new["weight"].is_scalar
        if matrix and getattr(ctrl, "_cycle_built", None) is not None:
            errors.append(
                f"task {task.name!r}: weight = {new['weight']!r} refused: a controller's compiled cycle takes scalar "
                "weights (a matrix weight runs in the Python path: build the controller with it, or with "
                "compiled_cycle=False)"
            )
            continue
        if ctrl.check_gains_mode == "off":
            continue
        guard = _guard_of(ctrl)
        before = [_gains_of(t, None) for t in ctrl.stack.tasks]
        after = list(before)
        after[k] = _gains_of(task, new)
        configs = _configs(ctrl, guard)
        items = _items(ctrl, guard, after, ctrl.stack.schedule, configs)
        bad = [it for it in items if it.radius > 1.0 + _Loop.TOL]
        if not bad:
            continue
        prev = _items(ctrl, guard, before, ctrl.stack.schedule, configs)
        worse = [it for it, p in zip(items, prev) if it.radius > 1.0 + _Loop.TOL and it.radius > p.radius + 1e-9]
        if not worse:
            continue  # the stack was as unstable before: the change does not make it worse
        it = max(worse, key=lambda x: x.radius)
        what = ", ".join(f"{a} = {_value_text(a, v)}" for a, v in new.items())
        largest = _largest_values(ctrl, guard, task, k, new, after, items)
        refuse = ctrl.check_gains_mode == "error"
        msg = (
            f"task {task.name!r}: {what} {'refused' if refuse else 'made although unstable'} (controller "
            f"{ctrl.backend!r}, control period {ctrl.control_dt * 1e3:g} ms): "
            f"{_margin_of_item(ctrl, guard, it).sentence()}; {largest}"
        )
        if refuse:
            errors.append(msg + "; the old value stays in force")
        else:
            warnings.append(msg + " (check_gains='warn')")
    _report(errors, warnings)


def _report(errors: list[str], warnings: list[str]) -> None:
    """Raise the refusals, else log the warnings (a change refused by one controller is not made)."""
    if errors:
        raise GainError("; ".join(errors))
    for w in warnings:
        logger.warning("%s", w)


def _largest_values(
    ctrl: Any, guard: _Guard, task: Task, k: int, new: dict[str, Any], gains: list[dict[str, Any]], items: list[_Item]
) -> str:
    """The largest stable value of the changed attributes of task ``k`` (the others kept)."""
    attrs = [a for a in new if a != "weight" and new[a] is not None]
    parts = []
    if attrs:
        levels = {a: ("torque" if a in ("kp", "kd") else "acceleration") for a in attrs}
        for level in sorted(set(levels.values())):
            mine = [a for a in attrs if levels[a] == level]
            which = "".join("q" if a in ("kp", "accel_kp") else "v" for a in mine)
            its = [it for it in items if it.level == level]
            x = _largest_common_scale(guard, its, [k], tuple(which))
            vals = []
            for a in mine:
                g = new[a]
                top = float(np.linalg.eigvalsh(g.matrix).max())
                vals.append(
                    f"{a} = {x * top:.4g}{_UNITS[a]}" + ("" if g.is_scalar else " (a multiple of the new matrix)")
                )
            parts.append(" and ".join(vals))
    if "weight" in new:
        w = new["weight"]

        def stable(x: float) -> bool:
            if x <= 0.0:
                return True  # no weight: the task's acceleration map vanishes with task damping
            g2 = list(gains)
            g2[k] = dict(
                gains[k], weight=Gain(x * (w.value if w.is_scalar else w.matrix), task.dim, "w", definite=True)
            )
            for it in items:
                Cq, Cv = _terms(ctrl, guard, it.level, it.cfg, it.alpha, g2)
                if not _loop_of(guard, it.level, it.cfg).stable(Cq.sum(0), Cv.sum(0)):
                    return False
            return True

        x = _largest_stable_scale(stable, iterations=16)
        top = w.value if w.is_scalar else float(np.linalg.eigvalsh(w.matrix).max())
        parts.append(f"weight = {x * top:.4g}")
    return "the largest stable " + ", ".join(parts) + " with the other gains kept"


def vet_schedule_change(stack: TaskStack, schedule: Any, what: str) -> None:
    """Check a priority change of ``stack`` (``schedule``: the schedule it would make) against
    every controller that uses the stack, before it is made (see :func:`vet_task_change`);
    the message gives the largest common factor on every task's gains that would make the
    new priorities stable."""
    errors: list[str] = []
    warnings: list[str] = []
    for ctrl in _watchers_of(stack):
        if ctrl.stack is not stack or ctrl.check_gains_mode == "off":
            continue
        guard = _guard_of(ctrl)
        gains = [_gains_of(t, None) for t in stack.tasks]
        configs = _configs(ctrl, guard)
        items = _items(ctrl, guard, gains, schedule, configs)
        bad = [it for it in items if it.radius > 1.0 + _Loop.TOL]
        if not bad:
            continue
        prev = {
            (it.level, id(it.cfg), it.alpha.tobytes()): it.radius
            for it in _items(ctrl, guard, gains, stack.schedule, configs)
        }
        worse = [it for it in bad if it.radius > prev.get((it.level, id(it.cfg), it.alpha.tobytes()), 0.0) + 1e-9]
        if not worse:
            continue
        it = max(worse, key=lambda x: x.radius)
        scale = _largest_common_scale(guard, items)
        refuse = ctrl.check_gains_mode == "error"
        msg = (
            f"the priority change {what!r} {'refused' if refuse else 'made although unstable'} (controller "
            f"{ctrl.backend!r}, control period {ctrl.control_dt * 1e3:g} ms): "
            f"{_margin_of_item(ctrl, guard, it).sentence()}; the largest stable factor on every task's gains "
            f"under it is {scale:.4g}"
        )
        if refuse:
            errors.append(msg + "; the schedule stays as it was")
        else:
            warnings.append(msg + " (check_gains='warn')")
    _report(errors, warnings)
