"""Controllers: the analytical reference (paper eq. 5) and the QP backend."""

from __future__ import annotations

from typing import Any

from ..errors import UnknownBackendError
from .analytical import AnalyticalController
from .base import Controller, ControlResult
from .joint_limits import JointLimitBounds
from .qp_controller import FORMULATIONS, LinearConstraint, QPController
from .qp_problem import QPProblem, QPSolution
from .solvers import QPSolver, available_solvers, make_solver

__all__ = [
    "BACKENDS",
    "FORMULATIONS",
    "AnalyticalController",
    "ControlResult",
    "Controller",
    "JointLimitBounds",
    "LinearConstraint",
    "QPController",
    "QPProblem",
    "QPSolution",
    "QPSolver",
    "available_solvers",
    "make_controller",
    "make_solver",
]

BACKENDS = ("analytical", "qp")


def make_controller(backend: str, robot: Any, stack: Any, **options: Any) -> Controller:
    """A controller by backend name (``"analytical"`` or ``"qp"``); options go to its class."""
    if backend == "analytical":
        return AnalyticalController(robot, stack, **options)
    if backend == "qp":
        return QPController(robot, stack, **options)
    raise UnknownBackendError(backend, BACKENDS)
