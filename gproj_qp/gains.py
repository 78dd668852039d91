r"""Gains scaled to the robot, and the stability of the discrete control loop.

**Why gains can be unstable.** A torque-level task law :math:`w = K_p e + K_d \dot e`
commanded through :math:`\tau = J^T w` gives the closed-loop task dynamics
:math:`\ddot x = A\,(K_p e + K_d \dot e)` with the *mobility* :math:`A = J M^{-1} J^T`
(1/kg, 1/(kg m^2)). The controller samples the state every control period :math:`T` and
holds its torque (zero-order hold); the plant integrates semi-implicitly. Along an
eigen-direction of :math:`A` with eigenvalue :math:`\lambda`, with
:math:`a = T k_d \lambda` and :math:`b = T^2 k_p \lambda`, the sampled loop

.. math::  x_{k+1} = x_k + T v_{k+1}, \qquad v_{k+1} = v_k - (b/T)\,x_k - a\,v_k

has the characteristic polynomial :math:`z^2 - (2 - a - b) z + (1 - a)`, stable (Jury)
if and only if :math:`0 < a < 2` and :math:`2a + b < 4`, i.e.

.. math::  \lambda\,(2 T k_d + T^2 k_p) < 4 .

The **margin** :math:`\mu = \lambda_{max}\big((2 T K_d + T^2 K_p)\,A\big) / 4` is < 1 for
a stable loop (exact for scalar gains, and for matrix gains proportional to one another),
and the largest stable damping with the task's stiffness is
:math:`k_{d,max} = (4/\lambda - T^2 k_p) / (2T)`. A light distal joint (small
:math:`m_{ii}`, large :math:`\lambda`) is where it bites: the issue's iiwa with
:math:`k_d = 5` N m s/rad on a 0.001 kg m^2 wrist at T = 2 ms has :math:`a = 10`.

The acceleration-level gains of the ``dynamics`` formulation act on
:math:`\ddot x = a^*` directly (:math:`\lambda = 1`): :math:`2 T k^a_d + T^2 k^a_p < 4`.

:func:`gain_margins` evaluates each task on its own (unprojected: a task alone on the
robot, the worst case of the paper's projections) at the robot's ``q0`` and at random
configurations inside the joint limits. Implicit joint damping of the plant (MuJoCo's
``implicit``/``implicitfast`` integrators) adds :math:`h D` to the mass matrix seen by
one plant step ``h``; it is included.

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
    "auto_gains",
    "check_stack_gains",
    "gain_margins",
    "mobility_samples",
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
        where = "at q0" if self.at_home >= self.margin else "at a configuration inside the joint limits"
        verdict = "unstable" if not self.stable else "stable"
        worst = f"margin {self.margin:.3g} {where}, stable below 1"
        kd_max = (
            f"the largest stable {names[1]} with this {names[0]} is {self.kd_max:.4g}"
            if self.kd_max > 0.0
            else f"{names[0]} alone is too stiff for this period (no {names[1]} makes it stable)"
        )
        return (
            f"task {self.task!r}: {names[0]} = {self.kp:.4g}, {names[1]} = {self.kd:.4g} at a control period of "
            f"{self.dt * 1e3:g} ms are {verdict} ({worst}); {kd_max}"
        )


def _effective_inverse_mass(robot: Robot, M: np.ndarray) -> np.ndarray:
    """M^-1 as one plant step sees it (implicit joint damping adds h D to M)."""
    m = robot.mj_model
    implicit = int(m.opt.integrator) in (
        int(mujoco.mjtIntegrator.mjINT_IMPLICIT),
        int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST),
    )
    M = np.triu(M) + np.triu(M, 1).T  # Pinocchio fills the upper triangle
    Me = M + (robot.dt * np.diag(robot.damping) if implicit else 0.0)
    return np.linalg.inv(Me)


def _configurations(robot: Robot, configurations: int, seed: int, q0: Any) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.q_min), robot.q_min, -np.pi)
    hi = np.where(np.isfinite(robot.q_max), robot.q_max, np.pi)
    home = robot.q0 if q0 is None else as_vector(q0, robot.nv, "q0 [rad]")
    return [np.array(home, dtype=float)] + [lo + (hi - lo) * rng.random(robot.nv) for _ in range(int(configurations))]


def mobility_samples(
    robot: Robot, tasks: list[Task], *, configurations: int = DEFAULT_CONFIGURATIONS, seed: int = 0, q0: Any = None
) -> tuple[list[np.ndarray], list[list[np.ndarray]]]:
    """The configurations (``q0`` first) and, per configuration, each task's mobility
    ``J M^-1 J^T`` (task units per N or N m, per s^2)."""
    qs = _configurations(robot, configurations, seed, q0)
    out: list[list[np.ndarray]] = []
    for q in qs:
        state = robot.state(q)
        Minv = _effective_inverse_mass(robot, state.mass_matrix)
        row = []
        for task in tasks:
            J = task.compute(state, 0.0).jacobian
            row.append(J @ Minv @ J.T)
        out.append(row)
    return qs, out


def _rho(C: np.ndarray, A: np.ndarray) -> float:
    """Largest eigenvalue of C A (C, A symmetric PSD): of C^1/2 A C^1/2."""
    w, V = np.linalg.eigh(C)
    s = V * np.sqrt(np.clip(w, 0.0, None))
    return float(np.linalg.eigvalsh(s.T @ A @ s).max())


def _margin_for(kp: np.ndarray, kd: np.ndarray, dt: float, A: np.ndarray) -> float:
    return _rho(2.0 * dt * kd + dt * dt * kp, A) / 4.0


def _kd_max(kp: np.ndarray, kd: np.ndarray, dt: float, As: list[np.ndarray]) -> float:
    """Largest s * |kd| keeping every margin < 1 (bisection on s; exact for scalars)."""
    if max(_rho(dt * dt * kp, A) for A in As) >= 4.0:
        return 0.0
    kd_norm = float(np.linalg.eigvalsh(kd).max())
    direction = kd / kd_norm if kd_norm > 0.0 else np.eye(kd.shape[0])
    lo, hi = 0.0, 1.0
    while max(_margin_for(kp, hi * direction, dt, A) for A in As) < 1.0 and hi < 1e12:
        lo, hi = hi, 2.0 * hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if max(_margin_for(kp, mid * direction, dt, A) for A in As) < 1.0:
            lo = mid
        else:
            hi = mid
    return lo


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
    """Stability margins of the tasks' gains at the control period ``dt`` [s].

    ``level``: ``"torque"`` (kp, kd: analytical and ``wrench``) or ``"acceleration"``
    (accel_kp, accel_kd: ``dynamics``)."""
    dt = as_float(dt, "control period dt [s]", low=0.0, low_open=True)
    if level not in ("torque", "acceleration"):
        raise InputError(f"level must be 'torque' or 'acceleration', got {level!r}")
    if level == "torque":
        qs, mob = mobility_samples(robot, tasks, configurations=configurations, seed=seed, q0=q0)
    out = []
    for k, task in enumerate(tasks):
        if level == "torque":
            kp, kd = task.kp.matrix, task.kd.matrix
            As = [row[k] for row in mob]
        else:
            if task.accel_kp is None or task.accel_kd is None:
                continue
            kp, kd = task.accel_kp.matrix, task.accel_kd.matrix
            qs = [np.array(robot.q0)]
            As = [np.eye(task.dim)]
        margins = [_margin_for(kp, kd, dt, A) for A in As]
        worst = int(np.argmax(margins))
        out.append(
            GainMargin(
                task=task.name,
                level=level,
                margin=float(margins[worst]),
                at_home=float(margins[0]),
                kd_max=_kd_max(kp, kd, dt, As),
                kd=float(np.linalg.eigvalsh(kd).max()),
                kp=float(np.linalg.eigvalsh(kp).max()),
                dt=dt,
                worst_q=tuple(float(x) for x in qs[worst]),
            )
        )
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
            logger.warning("%s; stable at q0, but not everywhere inside the joint limits", m.sentence())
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
    ``Lambda = (J M^-1 J^T)^-1`` (directions the task barely moves at ``q`` are capped at
    1000 times the lightest). Default bandwidth: the task type's (posture 3 rad/s, frames
    10 rad/s)."""
    w = as_float(
        bandwidth if bandwidth is not None else task.default_bandwidth, f"task {task.name!r}: bandwidth [rad/s]",
        low=0.0, low_open=True,
    )  # fmt: skip
    z = as_float(damping_ratio, f"task {task.name!r}: damping_ratio", low=0.0, low_open=True, high=10.0)
    state = robot.state(robot.q0 if q is None else as_vector(q, robot.nv, "q [rad]"))
    Minv = _effective_inverse_mass(robot, state.mass_matrix)
    J = task.compute(state, 0.0).jacobian
    A = J @ Minv @ J.T
    ev, V = np.linalg.eigh(0.5 * (A + A.T))
    if ev.max() <= 0.0:
        raise GainError(f"task {task.name!r} cannot move at this configuration (J = 0): no gains to scale")
    ev = np.clip(ev, ev.max() * 1e-3, None)
    Lam = (V / ev) @ V.T
    Lam = 0.5 * (Lam + Lam.T)
    return AutoGains(w * w * Lam, 2.0 * z * w * Lam, w * w, 2.0 * z * w, Lam, w, z)
