r"""The analytical reference controller of the paper (eq. 5).

.. math::  \tau = g(q) + \sum_i P_i(\alpha_i) J_i^T w_i,
           \qquad w_i = K_{p,i} e_i + K_{d,i} \dot e_i

with every projector recomputed at every cycle from the stack's current priority matrix.
The LWR's joint-impedance layer (paper eq. 6) is gravity compensation plus joint damping
D; the damping is a property of the plant (MuJoCo joint damping, integrated implicitly),
so the command applies none explicitly. No limit is enforced: the command may exceed the
torque limits (the plant saturates) -- that is what the QP backend adds.
"""

from __future__ import annotations

import numpy as np

from .base import Controller, ControlResult, CycleInputs

__all__ = ["AnalyticalController"]


class AnalyticalController(Controller):
    """``tau = g + sum_i P_i J_i^T w_i`` (paper eq. 5)."""

    backend = "analytical"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        lib = self.projector._lib  # the native kernels, if the projector uses them
        self._native = lib.gproj_analytical_torque if lib is not None else None
        if self._native is not None:
            self._W = np.empty(self.stack.dim)
            self._v = np.empty(self.nv)
            self._g = np.empty(self.nv)
            self._bs = self.projector._block_start
            self._ptrs = (
                self._bs.ctypes.data,
                self._P.ctypes.data,
                self._J.ctypes.data,
                self._W.ctypes.data,
                self._g.ctypes.data,
                self._v.ctypes.data,
            )

    def _command(self, inputs: CycleInputs) -> ControlResult:
        P = inputs.projectors
        wrenches = [task.wrench(terms) for task, terms in zip(self.stack.tasks, inputs.terms)]
        if self._native is not None and P is self._P and inputs.jacobian is self._J:
            W = self._W
            for sl, w in zip(self._rows, wrenches):
                W[sl] = w
            self._g[:] = inputs.state.gravity
            tau = np.empty(self.nv)
            bs, Pp, Jp, Wp, gp, vp = self._ptrs
            self._native(self.nv, len(self.stack), bs, Pp, Jp, Wp, gp, vp, tau.ctypes.data)
            return ControlResult(tau, status="ok", task_commands=wrenches)
        tau = inputs.state.gravity.copy()
        for i, (w, terms) in enumerate(zip(wrenches, inputs.terms)):
            tau += P[i] @ (terms.jacobian.T @ w)
        return ControlResult(tau, status="ok", task_commands=wrenches)
