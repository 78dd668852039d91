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
Each task is checked on its own (unprojected: the task alone on the robot, the worst case
of the paper's projections), at the robot's ``q0`` and at random configurations inside
the joint limits. The acceleration-level gains of the ``dynamics`` formulation act on
:math:`\ddot x = a^*` (the model cancels the inertia): margin
:math:`(2 T k^a_d + T^2 k^a_p) / 4`.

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

import mujoco
import numpy as np

from .errors import GainError, InputError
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
    "auto_gains",
    "check_stack_gains",
    "gain_margins",
    "stable_gain_table",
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
