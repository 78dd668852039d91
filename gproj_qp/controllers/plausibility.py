"""Implausible measured states: what no sensor reading of a working robot can be.

A finite state can still be nonsense (a unit error, a wrong offset, an uninitialised
buffer): the model algorithms then give finite but meaningless torques (q = 1e300 gave
5e300 N m). Every controller refuses such a cycle (the safe torque, ``fallback=True``,
status ``"implausible state"``, the message naming the coordinate, its value and the
range expected) when

* a joint is more than :data:`POSITION_MARGIN` (2 pi) beyond a finite limit, or
  ``|q| > ``:data:`UNLIMITED_POSITION` for a joint without limits;
* a joint moves faster than :data:`VELOCITY_FACTOR` (100) times its velocity limit, or
  ``|dq| > ``:data:`UNLIMITED_VELOCITY` without a limit (and the base's six velocities);
* a floating base's quaternion (Pinocchio's ``q[3:7]``, x y z w) has a norm more than
  :data:`QUATERNION_TOLERANCE` from 1 (a zero quaternion too), or its position is beyond
  :data:`BASE_POSITION`.

The bounds are far outside anything a controller should see, so that a state near a limit
(the limits' own business) is never refused here. The check costs one norm per cycle on a
fixed base (:attr:`StateBounds.radius`: below it every coordinate is inside its bounds),
three on a floating base (its quaternion's, its position's, the joints' and velocities');
the exact comparisons run only when a norm is past its bound.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

__all__ = [
    "BASE_POSITION",
    "POSITION_MARGIN",
    "QUATERNION_TOLERANCE",
    "UNLIMITED_POSITION",
    "UNLIMITED_VELOCITY",
    "VELOCITY_FACTOR",
    "StateBounds",
]

#: [rad] (or [m], a slide joint) beyond a finite joint limit
POSITION_MARGIN = 2.0 * math.pi
#: [rad] (or [m]) |q| of a joint without limits
UNLIMITED_POSITION = 1e3
#: times a joint's velocity limit
VELOCITY_FACTOR = 100.0
#: [rad/s] (or [m/s]) |dq| of a joint without a velocity limit, and of each of a floating
#: base's six velocities [m/s, rad/s]
UNLIMITED_VELOCITY = 1e4
#: |norm - 1| of a floating base's quaternion
QUATERNION_TOLERANCE = 1e-3
#: [m] |p| of each coordinate of a floating base's position
BASE_POSITION = 1e5


class StateBounds:
    """The plausible ranges of a robot's ``q`` and ``dq`` (see the module), precomputed."""

    def __init__(self, robot) -> None:
        self.floating = bool(robot.floating)
        n = robot.n_joints
        m = robot.mj_model
        first = 1 if self.floating else 0
        slide = [int(m.jnt_type[first + j]) == int(mujoco.mjtJoint.mjJNT_SLIDE) for j in range(n)]
        self._units = [("m", "m/s") if s else ("rad", "rad/s") for s in slide]
        q_min, q_max = np.asarray(robot.q_min, dtype=float), np.asarray(robot.q_max, dtype=float)
        self._q_min, self._q_max = q_min, q_max
        lo = np.where(np.isfinite(q_min), q_min - POSITION_MARGIN, -UNLIMITED_POSITION)
        hi = np.where(np.isfinite(q_max), q_max + POSITION_MARGIN, UNLIMITED_POSITION)
        v_max = np.asarray(robot.v_max, dtype=float)
        self._v_max = v_max
        v_abs = np.where(np.isfinite(v_max), VELOCITY_FACTOR * v_max, UNLIMITED_VELOCITY)
        self._names = list(robot.joint_names)
        off_q, off_v = (7, 6) if self.floating else (0, 0)
        self._qj = slice(off_q, off_q + n)  # the joints' entries of q and dq
        self._vj = slice(off_v, off_v + n)
        self._lo, self._hi, self._v_abs = lo, hi, v_abs
        r = min(float(np.min(-lo, initial=np.inf)), float(np.min(hi, initial=np.inf)))
        r = max(min(r, float(np.min(v_abs, initial=np.inf))), 0.0)
        #: |(q, dq)| (one Euclidean norm of both) below which every coordinate is inside its
        #: bounds; -1 for a floating base (its quaternion is checked every cycle)
        self.radius = -1.0 if self.floating else r
        # a floating base's quick test: |(joints' q, dq)| below this (the base's velocities
        # included: their bound is larger), its position and its quaternion's norm in bounds
        self._radius_joints = min(r, UNLIMITED_VELOCITY)

    def check(self, q: np.ndarray, dq: np.ndarray) -> str | None:
        """Why ``(q, dq)`` (1-D float arrays of the robot's sizes) is implausible, or None
        (a non-finite state too: the cycle's finiteness check reports it)."""
        if self.floating:  # every cycle: norms first (about 1 us on the G1), the comparisons past them
            ql = q.tolist()
            hyp = math.hypot
            if (
                abs(hyp(*ql[3:7]) - 1.0) <= QUATERNION_TOLERANCE
                and hyp(*ql[:3]) <= BASE_POSITION
                and hyp(*ql[7:], *dq.tolist()) <= self._radius_joints
            ):
                return None
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            return None
        if self.floating:
            quat = q[3:7]
            norm = math.sqrt(float(quat @ quat))
            if not abs(norm - 1.0) <= QUATERNION_TOLERANCE:
                return (
                    f"the floating base's quaternion q[3:7] (x y z w) = {np.round(quat, 6).tolist()} has norm "
                    f"{norm:.6g}: expected a unit quaternion (|norm - 1| <= {QUATERNION_TOLERANCE:g})"
                )
            far = np.flatnonzero(np.abs(q[:3]) > BASE_POSITION)
            if far.size:
                i = int(far[0])
                return (
                    f"the floating base's position q[{i}] = {q[i]:.6g} m: expected |q[{i}]| <= {BASE_POSITION:g} m "
                    "(a plausible base position)"
                )
            fast = np.flatnonzero(np.abs(dq[:6]) > UNLIMITED_VELOCITY)
            if fast.size:
                i = int(fast[0])
                what = "linear velocity [m/s]" if i < 3 else "angular velocity [rad/s]"
                return (
                    f"the floating base's {what} dq[{i}] = {dq[i]:.6g}: expected |dq[{i}]| <= "
                    f"{UNLIMITED_VELOCITY:g} (a plausible base velocity)"
                )
        qj, vj = q[self._qj], dq[self._vj]
        out = np.flatnonzero((qj < self._lo) | (qj > self._hi))
        if out.size:
            j = int(out[0])
            unit = self._units[j][0]
            x, lo, hi = float(qj[j]), float(self._q_min[j]), float(self._q_max[j])
            more = f" (and {out.size - 1} more joint(s))" if out.size > 1 else ""
            if math.isfinite(lo if x < lo else hi):
                beyond = lo - x if x < lo else x - hi
                return (
                    f"joint {self._names[j]!r} is at {x:.6g} {unit}, {beyond:.4g} {unit} beyond its range "
                    f"[{lo:.4g}, {hi:.4g}] {unit}: expected within [{self._lo[j]:.4g}, {self._hi[j]:.4g}] {unit} "
                    f"(at most {POSITION_MARGIN:.4g} {unit} beyond a limit){more}"
                )
            return (
                f"joint {self._names[j]!r} (no position limit) is at {x:.6g} {unit}: expected "
                f"|q| <= {UNLIMITED_POSITION:g} {unit}{more}"
            )
        fast = np.flatnonzero(np.abs(vj) > self._v_abs)
        if fast.size:
            j = int(fast[0])
            unit = self._units[j][1]
            x, v = float(vj[j]), float(self._v_max[j])
            more = f" (and {fast.size - 1} more joint(s))" if fast.size > 1 else ""
            if math.isfinite(v):
                return (
                    f"joint {self._names[j]!r} moves at {x:.6g} {unit}, {abs(x) / v:.4g} times its velocity limit "
                    f"{v:.4g} {unit}: expected |dq| <= {self._v_abs[j]:.4g} {unit} ({VELOCITY_FACTOR:g} times the "
                    f"limit){more}"
                )
            return (
                f"joint {self._names[j]!r} (no velocity limit) moves at {x:.6g} {unit}: expected "
                f"|dq| <= {UNLIMITED_VELOCITY:g} {unit}{more}"
            )
        return None
