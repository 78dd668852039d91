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

import ctypes

import numpy as np

from .base import Controller, ControlResult, CycleInputs

__all__ = ["AnalyticalController"]


class AnalyticalController(Controller):
    """``tau = g + sum_i P_i J_i^T w_i`` (paper eq. 5)."""

    backend = "analytical"
    needs_dynamics = False  # g only: no M, no h

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        lib = self.projector._lib  # the native kernels, if the projector uses them
        self._native = lib.gproj_analytical_torque_s if lib is not None else None
        if self._native is not None:
            from .. import native

            self._W = np.empty(self.stack.dim)
            self._v = np.empty(self.nv)
            self._g = np.empty(self.nv)
            self._tau = np.empty(self.nv)
            self._bs = self.projector._block_start
            # one prebuilt argument struct: the call converts one pointer, not nine
            self._args = native.AnalyticalArgs(
                n=self.nv,
                nt=len(self.stack),
                block_start=self._bs.ctypes.data,
                P=self._P.ctypes.data,
                J=self._J.ctypes.data,
                W=self._W.ctypes.data,
                g=self._g.ctypes.data,
                v=self._v.ctypes.data,
                tau=self._tau.ctypes.data,
            )
            self._args_addr = ctypes.addressof(self._args)
        self._setup_compiled_cycle("analytical")

    def _compiled(self, q: np.ndarray, dq: np.ndarray, t: float) -> ControlResult | None:
        alpha = self.stack.alpha_at(t)
        cyc = self._cycle
        if cyc.run(q, dq, t, alpha) != 0:
            return None  # a non-finite state or torque: the Python path diagnoses it
        tau = self._tau
        E, W = cyc.E.copy(), self._W.copy()
        rows = self._rows
        return ControlResult(
            tau.copy(),
            status="ok",
            task_commands=[W[r] for r in rows],
            task_errors=[E[r] for r in rows],
            alpha=alpha,
        )

    def _command(self, inputs: CycleInputs) -> ControlResult:
        P = inputs.projectors
        wrenches = [task.wrench(terms) for task, terms in zip(self.stack.tasks, inputs.terms)]
        if self._native is not None and P is self._P and inputs.jacobian is self._J:
            W = self._W
            for sl, w in zip(self._rows, wrenches):
                W[sl] = w
            self._g[:] = inputs.state.gravity
            self._native(self._args_addr)
            return ControlResult(self._tau.copy(), status="ok", task_commands=wrenches)
        tau = inputs.state.gravity.copy()
        for i, (w, terms) in enumerate(zip(wrenches, inputs.terms)):
            tau += P[i] @ (terms.jacobian.T @ w)
        return ControlResult(tau, status="ok", task_commands=wrenches)
