r"""Joint position and velocity limits as bounds on the next joint acceleration.

The plant integrates one control period ``dt`` with semi-implicit Euler (MuJoCo):
:math:`\dot q^+ = \dot q + dt\,\ddot q`, :math:`q^+ = q + dt\,\dot q^+`. A bound on
:math:`\ddot q` is *viable* (after Del Prete, "Joint position and velocity bounds in
discrete-time acceleration/torque control of robot manipulators", RA-L 2018) if from the
next state the joint can still stop before its position limit with a deceleration of at
most :math:`a_{max}`:

.. math:: \dot q^+ \le \sqrt{2 a_{max} (q_{max} - q^+)}
          \iff \dot q^+ \le u_{max} = -a_{max} dt + \sqrt{a_{max}^2 dt^2 + 2 a_{max} (q_{max} - q)}

(and symmetrically at :math:`q_{min}`), intersected with the velocity limit
:math:`|\dot q^+| \le v_{max}`. This implies :math:`q^+ \le q_{max}` (no separate
position bound is needed), and if the current state is viable, decelerating at
:math:`a_{max}` always satisfies it, so the bounds are compatible with any torque limit
that can deliver :math:`a_{max}`; the QP keeps them soft (an exact penalty) so a cycle
where the torque limits cannot deliver it is still solved, with the excursion reported.
With semi-implicit Euler the discrete stopping distance is shorter than
:math:`\dot q^2 / 2 a_{max}`, so the continuous-time bound is conservative.

Smooth approach to the velocity limit: its acceleration bound is
:math:`(v_{max} - \dot q) / \tau` with a time constant :math:`\tau \ge dt`
(``time_constant``): the next velocity is the convex combination
:math:`(1 - dt/\tau)\,\dot q + (dt/\tau)\,v_{max}`, so it never passes the limit, but a
joint reaches it exponentially instead of hitting it, which avoids a torque step the
cycle it arrives. The viability bound stays a one-step bound: its curve moves as the
joint approaches its limit, and a velocity that only converged to it would lag behind
and overshoot the position limit.

Smooth approach to the position limit (``position_time_constant`` :math:`T`): near its
limit, at rest, the one-step bound is :math:`\approx (q_{max} - q)/dt^2`, so a position
noise :math:`\sigma` moves it by :math:`\sigma/dt^2` (100 rad/s^2 for 1e-4 rad at 1 kHz)
and a joint resting on its limit makes the torque chatter. The bound

.. math:: \ddot q \le \max\big(\omega^2 (q_{max} - q) - 2\omega\dot q,\; -a_{max}\big),
          \qquad \omega = 1/T

(and its mirror) lets the joint approach its limit critically damped, so a joint that
rests on it sees a noise gain of :math:`\omega^2` (400 rad/s^2 per rad for 50 ms, 2500
times less than :math:`1/dt^2`). The clip at :math:`-a_{max}` keeps it compatible with
the viability bound, which stays in force as the hard guarantee: a joint arriving too
fast for the critically damped curve brakes at :math:`a_{max}` as before.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validation import as_vector, readonly

__all__ = ["JointLimitBounds"]


class JointLimitBounds:
    """Acceleration bounds [rad/s^2] from position [rad] and velocity [rad/s] limits.

    Args:
        q_min, q_max: position limits [rad] (a ``margin`` [rad] is kept inside them).
        v_max: velocity limits [rad/s] (``inf`` for none).
        a_max: deceleration available to stop a joint [rad/s^2] (per joint, > 0).
        dt: control period [s].
        time_constant: velocity-limit approach time constant [s] (>= dt; default dt, the
            hard bound).
        position_time_constant: position-limit approach time constant [s] (> 0; default
            ``None``: the viability bound alone).
    """

    def __init__(
        self,
        q_min: np.ndarray,
        q_max: np.ndarray,
        v_max: np.ndarray,
        a_max: np.ndarray,
        dt: float,
        *,
        margin: float = 0.0,
        position: bool = True,
        velocity: bool = True,
        time_constant: float | None = None,
        position_time_constant: float | None = None,
    ) -> None:
        n = len(q_min)
        self.q_min = readonly(as_vector(q_min, n, "q_min", finite=False) + margin)
        self.q_max = readonly(as_vector(q_max, n, "q_max", finite=False) - margin)
        if np.any(self.q_max <= self.q_min):
            raise InputError(f"joint position limits leave no room with margin {margin} rad")
        self.v_max = readonly(as_vector(v_max, n, "v_max", finite=False))
        self.a_max = readonly(as_vector(a_max, n, "a_max", allow_scalar=True))
        if np.any(self.a_max <= 0.0):
            raise InputError(f"a_max must be positive [rad/s^2], got {self.a_max.tolist()}")
        if not dt > 0.0:
            raise InputError(f"dt must be positive [s], got {dt}")
        self.dt = float(dt)
        tau = self.dt if time_constant is None else float(time_constant)
        if not tau >= self.dt:
            raise InputError(f"time_constant must be >= dt = {self.dt} s, got {tau}")
        self.time_constant = tau
        if position_time_constant is None:
            self.position_time_constant: float | None = None
        else:
            T = float(position_time_constant)
            if not (np.isfinite(T) and T > 0.0):
                raise InputError(f"position_time_constant must be a positive time [s], got {position_time_constant!r}")
            self.position_time_constant = T
            self._w = 1.0 / T
        self.position = bool(position)
        self.velocity = bool(velocity)
        # constants of the viability bound (joints without a finite limit get +-inf)
        a = self.a_max
        self._adt = a * self.dt
        self._adt2 = self._adt * self._adt
        self._two_a = 2.0 * a
        self._finite_hi = np.isfinite(self.q_max)
        self._finite_lo = np.isfinite(self.q_min)
        self._qmax = np.where(self._finite_hi, self.q_max, 0.0)
        self._qmin = np.where(self._finite_lo, self.q_min, 0.0)
        self._all_finite = bool(self._finite_hi.all() and self._finite_lo.all())
        # signed form for acceleration_bounds: row 0 is the lower limit, row 1 the upper;
        # with s = -1, +1 every bound reads s * ddq <= b (one array op per step for both)
        self._sign = np.array([[-1.0], [1.0]])
        self._L = np.vstack([self._qmin, self._qmax])
        self._inf_rows = ~np.vstack([self._finite_lo, self._finite_hi])
        self._vmax2 = np.vstack([self.v_max, self.v_max])

    def viability_bounds(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on the next velocity [rad/s] from the position limits (viability):
        ``u_max = -a dt + sqrt(a^2 dt^2 + 2 a (q_max - q))`` and its mirror at ``q_min``."""
        if not self.position:
            return np.full_like(q, -np.inf), np.full_like(q, np.inf)
        d_hi = np.maximum(self._qmax - q, 0.0)
        d_lo = np.maximum(q - self._qmin, 0.0)
        hi = np.sqrt(self._adt2 + self._two_a * d_hi) - self._adt
        lo = self._adt - np.sqrt(self._adt2 + self._two_a * d_lo)
        if not self._all_finite:
            hi[~self._finite_hi] = np.inf
            lo[~self._finite_lo] = -np.inf
        return lo, hi

    def _signed_bounds(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The position-limit and velocity-limit bounds in signed form (``s * ddq <= b``, row
        0 the lower limit with ``s = -1``, row 1 the upper), each None when switched off."""
        s = self._sign
        sdq = s * dq  # velocity towards each limit [rad/s]
        bp = None
        if self.position:
            D = s * (self._L - q)  # distance to each limit [rad], >= 0 inside
            bp = (np.sqrt(self._adt2 + self._two_a * np.maximum(D, 0.0)) - self._adt - sdq) / self.dt
            if self.position_time_constant is not None:
                w = self._w
                np.minimum(bp, np.maximum(w * w * D - 2.0 * w * sdq, -self.a_max), out=bp)
            if not self._all_finite:
                bp[self._inf_rows] = np.inf
        bv = (self._vmax2 - sdq) / self.time_constant if self.velocity else None
        return bp, bv

    def binding_limits(self, q: np.ndarray, dq: np.ndarray) -> tuple[list[str], list[str]]:
        """Per joint, which limit makes the lower and the upper acceleration bound at
        ``(q, dq)``: ``"q_min"``/``"q_max"`` (the position limit, through viability or the
        damped approach), ``"v_min"``/``"v_max"`` (the velocity limit), or ``""`` (none)."""
        bp, bv = self._signed_bounds(q, dq)
        inf = np.full((2, q.size), np.inf)
        bp = inf if bp is None else bp
        bv = inf if bv is None else bv
        names = (("q_min", "v_min"), ("q_max", "v_max"))
        out: list[list[str]] = [[], []]
        for side in (0, 1):
            for j in range(q.size):
                p_, v_ = bp[side, j], bv[side, j]
                out[side].append("" if not np.isfinite(min(p_, v_)) else names[side][0] if p_ <= v_ else names[side][1])
        return out[0], out[1]

    def acceleration_bounds(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(ddq_lo, ddq_hi)`` [rad/s^2] for the next control period.

        Computed in signed form (``s * ddq <= b`` with ``s = -1`` for the lower limit and
        ``+1`` for the upper), the same numbers as :meth:`viability_bounds` and the
        formulas of the module docstring (the compiled cycle computes them in C++, the
        same operations in the same order).
        Where the two sides cross (a joint past one limit moving the other way faster than
        its velocity limit: no acceleration meets both), both are their midpoint: a crossed
        row no slack could meet.
        """
        bp, bv = self._signed_bounds(q, dq)
        b = bp if bv is None else bv if bp is None else np.minimum(bp, bv, out=bp)
        if b is None:
            return np.full_like(q, -np.inf), np.full_like(q, np.inf)
        lo, hi = -b[0], b[1]
        crossed = lo > hi
        if crossed.any():
            mid = 0.5 * (lo[crossed] + hi[crossed])
            lo[crossed] = mid
            hi[crossed] = mid
        return lo, hi
