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

from typing import Any

import numpy as np

from ..errors import InputError
from .base import Controller, ControlResult, CycleInputs

__all__ = ["AnalyticalController"]


class AnalyticalController(Controller):
    """``tau = g + sum_i P_i J_i^T w_i`` (paper eq. 5)."""

    backend = "analytical"
    needs_dynamics = False  # g only: no M, no h

    def __init__(self, robot, stack, **kwargs) -> None:
        if getattr(robot, "floating", False):
            raise InputError(
                f"the analytical backend (paper eq. 5) needs a fixed base; {robot.name!r} has a floating base: "
                "use the QP backend (make_controller('qp', ...), --backend qp), which balances it on its contacts"
            )
        super().__init__(robot, stack, **kwargs)
        self.gain_margins = self.check_gains()
        self._setup_compiled_cycle(0)

    def _compiled_result(self, code: int, out: np.ndarray, t: float) -> ControlResult | None:
        if code < 0:
            return None  # a non-finite state or torque: the Python path diagnoses it
        return ControlResult._compiled(out, self._cycle.layout, "ok", self._rows)

    def _result_spec(self) -> tuple[Any, ...]:
        return ("ok", "ok", None, None, None)  # code 0 only (no QP): the status given above

    def _command(self, inputs: CycleInputs) -> ControlResult:
        P = inputs.projectors
        wrenches = [task.wrench(terms) for task, terms in zip(self.stack.tasks, inputs.terms)]
        tau = inputs.state.gravity.copy()
        for i, (w, terms) in enumerate(zip(wrenches, inputs.terms)):
            tau += P[i] @ (terms.jacobian.T @ w)
        return ControlResult(tau, status="ok", task_commands=wrenches)
