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

from .base import Controller, ControlResult, CycleInputs

__all__ = ["AnalyticalController"]


class AnalyticalController(Controller):
    """``tau = g + sum_i P_i J_i^T w_i`` (paper eq. 5)."""

    backend = "analytical"

    def _command(self, inputs: CycleInputs) -> ControlResult:
        tau = inputs.state.gravity.copy()
        P = inputs.projectors
        wrenches = []
        for i, (task, terms) in enumerate(zip(self.stack.tasks, inputs.terms)):
            w = task.wrench(terms)
            wrenches.append(w)
            tau += P[i] @ (terms.jacobian.T @ w)
        return ControlResult(tau, status="ok", task_commands=wrenches)
