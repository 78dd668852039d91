"""How heavy the robot really is: an on-line estimate of the plant's mass over the model's.

A floating-base robot whose links weigh 20 % more (or less) than its model gets 20 % too
little (or too much) torque against gravity and inertia from a model-based controller: the
G1 of ``g1-foot-switch`` sagged 2 cm, overshot its weight shift and fell when its foot was
released; the Go2 stood 5 cm low. The whole-body controller scales its model's inertia and
gravity, ``M <- alpha M``, ``h <- alpha (C v + g)`` (the joints' damping unscaled), by
``alpha``, estimated at every cycle from what the robot measures:

* ``"joints"`` (no sensor beyond the encoders; the default): the joints that hold no
  contact up (the G1's waist and arms: no contact force acts through them; a released
  foot's leg is left out, it touches the floor before its contact is engaged) obey
  ``tau - D v = alpha (M a + h)_free`` exactly, with ``a`` the
  measured acceleration (the velocity's change over a control period) and ``tau`` the torque
  sent the cycle before: ``alpha = <tau - D v, y> / <y, y>`` with ``y = (M a + h)_free``,
  both inner products low-pass filtered with ``time_constant`` (a ratio of averages,
  robust where ``y`` is small). Only consecutive cycles are compared (a gap in the loop
  leaves the torques between unknown). Where no joint is free (a quadruped: every joint
  holds a foot) the estimate stays at 1 (the controller says so at construction: use
  ``"loads"``).
* ``"loads"`` (foot force sensors: the Go2's): the contacts' measured normal loads against
  the model's weight, ``alpha = sum f_z / (m g)`` (the static balance), filtered alike
  from ``alpha = 1`` (the plant's first loads, as it settles on its feet, spike). The
  loop passes the loads to :meth:`~gproj_qp.controllers.wholebody.WholeBodyController.observe_loads`
  before each cycle (the simulation does, from the plant's contact forces).
* ``"off"``: ``alpha = 1``, or what the caller sets (a twin that follows another
  controller's estimate: ``WholeBodyController.mass_scale``).

``alpha`` is kept within [0.5, 2] (a fall or a collision must not make the model absurd).
The compiled cycle holds the same estimator (cpp/src/wholebody.cpp: MassEstimate); this is
its reference.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..validation import as_float

__all__ = ["MASS_ESTIMATES", "MassEstimate"]

MASS_ESTIMATES = ("joints", "loads", "off")
#: the estimate's range: mass ratios beyond it are taken as faults, not as the robot's weight
ALPHA_RANGE = (0.5, 2.0)


class MassEstimate:
    """The estimate ``alpha`` (see the module) of one whole-body controller.

    Args:
        robot: the floating-base robot (its Pinocchio model: which joints support which
            contact frame).
        contact_frames: each contact's frame id.
        mode: ``"joints"``, ``"loads"`` or ``"off"``.
        time_constant: [s] of the low-pass filter on the estimate's averages.
        dt: the control period [s].
        damping: the joints' viscous damping [N m s/rad] (nv entries, the base's zero).
    """

    def __init__(
        self, robot: Any, contact_frames: list[int], mode: str, time_constant: float, dt: float, damping: np.ndarray
    ) -> None:
        if mode not in MASS_ESTIMATES:
            from ..errors import UnknownNameError

            raise UnknownNameError(mode, MASS_ESTIMATES, what="mass estimate")
        self.mode = mode
        self.time_constant = as_float(time_constant, "mass_estimate_time_constant [s]", low=0.0, low_open=True)
        self.dt = float(dt)
        self.beta = self.dt / (self.time_constant + self.dt)
        self.damping = np.asarray(damping, dtype=float)
        self.mass = float(robot.mass)
        self.g0 = float(np.linalg.norm(robot.model.gravity.linear))
        model = robot.model
        nv = model.nv
        # per velocity index (>= 6): the contacts whose frame it supports
        self._holds = [np.zeros(len(contact_frames), dtype=bool) for _ in range(nv)]
        for k, f in enumerate(contact_frames):
            for j in model.supports[model.frames[f].parentJoint]:
                if j >= 2:  # (0: the universe, 1: the free flyer)
                    jm = model.joints[j]
                    for i in range(jm.idx_v, jm.idx_v + jm.nv):
                        self._holds[i][k] = True
        holds = np.array(self._holds[6:]) if nv > 6 else np.zeros((0, len(contact_frames)), dtype=bool)
        #: the joints that hold no contact up (velocity indices)
        self.free = 6 + np.flatnonzero(~holds.any(axis=1)) if holds.size else np.arange(6, nv)
        self.reset()

    def reset(self) -> None:
        if self.mode != "off" or not hasattr(self, "alpha"):  # (off: a scale set by the caller stays)
            self.alpha = 1.0
        # "loads": the filter starts from alpha = 1, as if one time constant of the model's
        # weight had been measured (the first loads, the plant settling on its feet, spike)
        self._num = self._den = self.mass * self.g0 if self.mode == "loads" else 0.0
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._t_prev = self._t = float("nan")
        self._loads: float | None = None

    def observe_loads(self, total: float) -> None:
        """The contacts' measured normal loads this cycle, summed [N] (mode ``"loads"``)."""
        self._loads = as_float(total, "measured normal load [N]", low=0.0)

    def update(self, M: np.ndarray, h: np.ndarray, v: np.ndarray, t: float) -> float:
        """At a cycle's start (time ``t`` [s]), with its model terms ``M`` (no damping term),
        ``h = C v + g`` [N m] and measured ``v``: the estimate updated from the last cycle's
        torque, if that cycle was the one before."""
        self._t = t
        nxt = abs(t - self._t_prev - self.dt) <= 1e-6 * self.dt
        if self.mode == "joints" and self._prev is not None and nxt:
            Mp, hp, vp, rhs = self._prev  # the free rows of the last cycle's M and h, its v, tau - D v
            y = Mp @ ((v - vp) / self.dt) + hp
            self._num += self.beta * (float(rhs @ y) - self._num)
            self._den += self.beta * (float(y @ y) - self._den)
        elif self.mode == "loads" and self._loads is not None:
            self._num += self.beta * (self._loads - self._num)
            self._den += self.beta * (self.mass * self.g0 - self._den)
            self._loads = None
        if self._den > 1e-12:
            self.alpha = float(np.clip(self._num / self._den, *ALPHA_RANGE))
        return self.alpha

    def remember(self, M: np.ndarray, h: np.ndarray, v: np.ndarray, tau: np.ndarray | None) -> None:
        """At a cycle's end: what the next update compares (``tau`` [N m] the torque sent,
        None after a failed cycle: nothing to compare)."""
        self._t_prev = self._t
        if self.mode != "joints" or tau is None:
            self._prev = None
            return
        rows = self.free
        if rows.size == 0:
            self._prev = None
            return
        sent = tau[rows - 6] - self.damping[rows] * v[rows]
        self._prev = (M[rows].copy(), h[rows].copy(), v.copy(), sent)
