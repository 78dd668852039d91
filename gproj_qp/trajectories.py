r"""Targets and trajectories that tasks sample at time ``t`` [s].

Every trajectory returns ``(position, velocity, acceleration)`` from :meth:`sample`, in
the task's units (m, m/s, m/s^2 for points; rad, rad/s, rad/s^2 for joints), with exact
derivatives.

* :class:`ConstantTarget`: a fixed point (or joint vector).
* :class:`Lemniscate`: Bernoulli's lemniscate (a figure of eight) in a plane,
  :math:`x = a \cos\theta / (1 + \sin^2\theta)`, :math:`y = a \sin\theta\cos\theta /
  (1 + \sin^2\theta)`, :math:`\theta = 2\pi t / T + \phi`; the paper's orbital period is
  :math:`T = 2\pi` s.
* :class:`MinimumJerk`: a smooth point-to-point move (quintic, zero velocity and
  acceleration at both ends).
* :class:`Waypoints`: a start point and a sequence of minimum-jerk moves, each at its own
  time, the target holding still between them (shift the centre of mass, lift a foot,
  put it down).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from .errors import InputError, RangeError, ShapeError
from .validation import as_float, as_vector, readonly

__all__ = ["ConstantTarget", "Lemniscate", "MinimumJerk", "Trajectory", "Waypoints", "as_trajectory", "sample_target"]


class Trajectory(ABC):
    """A target that moves: ``sample(t) -> (p, v, a)``.

    The package's trajectories are immutable once made (a compiled cycle samples its own copy
    of them: a field changed in place would leave the two apart); give the task a new one
    (``task.target = ...``) to change a target. A user's subclass is sampled in Python at
    every cycle and may do as it likes."""

    dim: int
    _frozen = False

    def __setattr__(self, name: str, value: Any) -> None:
        if self._frozen:
            raise InputError(
                f"a {type(self).__name__} cannot be changed once made (tried to set {name!r}): "
                "give the task a new trajectory (task.target = ...)"
            )
        object.__setattr__(self, name, value)

    def _freeze(self) -> None:
        object.__setattr__(self, "_frozen", True)

    @abstractmethod
    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at time ``t`` [s]."""

    def position(self, t: float) -> np.ndarray:
        return self.sample(t)[0]


class ConstantTarget(Trajectory):
    """A fixed target (zero velocity and acceleration)."""

    def __init__(self, value: Any, *, name: str = "target") -> None:
        self.value = readonly(as_vector(value, None, name))
        self.dim = self.value.shape[0]
        self._zero = readonly(np.zeros(self.dim))
        self._freeze()

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.value, self._zero, self._zero

    def __repr__(self) -> str:
        return f"ConstantTarget({self.value.tolist()})"


class Lemniscate(Trajectory):
    """Bernoulli's lemniscate of half-width ``size`` [m] in the plane spanned by ``axes``.

    Args:
        center: centre of the figure, world frame [m] (3,).
        size: half-width ``a`` [m]: the curve spans ``[-a, a]`` along the first axis and
            ``[-a/(2 sqrt 2), a/(2 sqrt 2)]`` along the second.
        period: orbital period ``T`` [s] (the paper's: 2 pi s).
        axes: two orthonormal world directions ``(u, v)`` spanning the plane; default
            ``u = y``, ``v = z`` (a vertical plane facing the robot).
        phase: initial parameter ``phi`` [rad]; 0 starts at ``center + a u``.
        t0: time [s] at which the parameter is ``phi``.
    """

    def __init__(
        self,
        center: Any,
        size: float,
        period: float = 2.0 * math.pi,
        *,
        axes: Any = ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
        phase: float = 0.0,
        t0: float = 0.0,
    ) -> None:
        self.center = readonly(as_vector(center, 3, "lemniscate center"))
        self.size = as_float(size, "lemniscate size", low=0.0, low_open=True)
        self.period = as_float(period, "lemniscate period", low=0.0, low_open=True)
        ax = np.array(axes, dtype=float)
        if ax.shape != (2, 3) or not np.all(np.isfinite(ax)):
            raise InputError(f"lemniscate axes must be two 3-D vectors, got {axes!r}")
        if not np.allclose(ax @ ax.T, np.eye(2), atol=1e-9):
            raise InputError(f"lemniscate axes must be orthonormal, got {ax.tolist()}")
        self.u = readonly(ax[0].copy())
        self.v = readonly(ax[1].copy())
        self.phase = as_float(phase, "lemniscate phase")
        self.t0 = as_float(t0, "lemniscate t0")
        self.dim = 3
        self._freeze()

    def planar(self, theta: float) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """Curve, first and second derivative w.r.t. ``theta`` in plane coordinates [m]."""
        a = self.size
        s, c = math.sin(theta), math.cos(theta)
        D = 1.0 + s * s
        x = a * c / D
        y = a * s * c / D
        dx = -a * s * (3.0 - s * s) / D**2
        dy = a * (1.0 - 3.0 * s * s) / D**2
        ddx = -a * c * (3.0 - 12.0 * s * s + s**4) / D**3
        ddy = -a * s * c * (10.0 - 6.0 * s * s) / D**3
        return (x, y), (dx, dy), (ddx, ddy)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        w = 2.0 * math.pi / self.period
        theta = w * (t - self.t0) + self.phase
        (x, y), (dx, dy), (ddx, ddy) = self.planar(theta)
        p = self.center + x * self.u + y * self.v
        v = w * (dx * self.u + dy * self.v)
        acc = w * w * (ddx * self.u + ddy * self.v)
        return p, v, acc

    def __repr__(self) -> str:
        return f"Lemniscate(center={self.center.tolist()}, size={self.size}, period={self.period})"


class MinimumJerk(Trajectory):
    """A quintic move from ``start`` to ``goal`` over ``[t0, t0 + duration]`` [s]."""

    def __init__(self, start: Any, goal: Any, t0: float, duration: float) -> None:
        self.start = readonly(as_vector(start, None, "start"))
        self.goal = readonly(as_vector(goal, self.start.shape[0], "goal"))
        self.t0 = as_float(t0, "t0")
        self.duration = as_float(duration, "duration", low=0.0, low_open=True)
        self.dim = self.start.shape[0]
        self._freeze()

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        T = self.duration
        tau = min(max((t - self.t0) / T, 0.0), 1.0)
        d = self.goal - self.start
        s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
        if 0.0 < tau < 1.0:
            ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / T
            dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (T * T)
        else:
            ds = dds = 0.0
        return self.start + s * d, ds * d, dds * d

    def __repr__(self) -> str:
        return f"MinimumJerk({self.start.tolist()} -> {self.goal.tolist()}, t0={self.t0}, T={self.duration})"


class Waypoints(Trajectory):
    """``start``, then the minimum-jerk ``moves`` ``(t0 [s], duration [s], goal)`` in time
    order (each from where the previous one ended; they may not overlap), still between them."""

    def __init__(self, start: Any, moves: Any) -> None:
        point = readonly(as_vector(start, None, "start"))
        self.dim = point.shape[0]
        self.start = point
        moves_out: list[MinimumJerk] = []
        t_end = -math.inf
        for k, mv in enumerate(moves):
            try:
                t0, T, goal = mv
            except (TypeError, ValueError):
                raise InputError(f"move {k} must be (t0 [s], duration [s], goal), got {mv!r}") from None
            t0 = as_float(t0, f"move {k}: t0 [s]")
            if t0 < t_end - 1e-12:
                raise RangeError(f"move {k} starts at {t0:g} s, before the previous move ends ({t_end:g} s)")
            m = MinimumJerk(point, goal, t0, T)
            moves_out.append(m)
            point = m.goal
            t_end = m.t0 + m.duration
        self.moves: tuple[MinimumJerk, ...] = tuple(moves_out)
        self._zero = readonly(np.zeros(self.dim))
        self._freeze()

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        point = self.start
        for m in self.moves:
            if t < m.t0:
                return point, self._zero, self._zero
            if t < m.t0 + m.duration:
                return m.sample(t)
            point = m.goal
        return point, self._zero, self._zero

    def __repr__(self) -> str:
        return f"Waypoints({self.start.tolist()}, {len(self.moves)} moves)"


def as_trajectory(target: Any, dim: int, name: str) -> Trajectory:
    """A :class:`Trajectory` from a trajectory or a constant vector of length ``dim``."""
    if isinstance(target, Trajectory):
        if target.dim != dim:
            raise RangeError(f"{name}: the trajectory has dimension {target.dim}, the task needs {dim}")
        return target
    return ConstantTarget(as_vector(target, dim, name), name=name)


#: The package's trajectories: their samples are three float vectors of ``dim`` by construction.
_OWN = (ConstantTarget, Lemniscate, MinimumJerk, Waypoints)


def sample_target(target: Trajectory, t: float, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``target.sample(t)``, where a user's subclass's answer is checked: three vectors of
    ``target.dim`` floats (position, velocity, acceleration), else a
    :class:`~gproj_qp.errors.ShapeError` naming ``name`` (a task's target)."""
    out = target.sample(t)
    if type(target) in _OWN:
        return out
    what = f"{name}: {type(target).__name__}.sample(t) must return (p, v, a), three vectors of {target.dim} floats"
    try:
        p, v, a = out
        p, v, a = (np.asarray(x, dtype=float) for x in (p, v, a))
    except (TypeError, ValueError):
        raise ShapeError(f"{what}, got {out!r:.200}") from None
    if p.shape != (target.dim,) or v.shape != p.shape or a.shape != p.shape:
        raise ShapeError(f"{what}, got shapes {p.shape}, {v.shape}, {a.shape}")
    return p, v, a
