"""Controllers: the analytical reference (paper eq. 5) and the QP backend."""

from __future__ import annotations

from typing import Any

from ..errors import InputError, UnknownBackendError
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
    "option_names",
]

BACKENDS = ("analytical", "qp")


def option_names(backend: str) -> tuple[str, ...]:
    """The keyword options a backend's controller accepts (its own and every backend's)."""
    import inspect

    classes = {"analytical": AnalyticalController, "qp": QPController}
    if backend not in classes:
        raise UnknownBackendError(backend, BACKENDS)
    names: set[str] = set()
    for cls in classes[backend].__mro__:
        init = cls.__dict__.get("__init__")
        if init is None:
            continue
        for p in inspect.signature(init).parameters.values():
            if p.kind == p.KEYWORD_ONLY:
                names.add(p.name)
    return tuple(sorted(names))


def make_controller(backend: str, robot: Any, stack: Any, **options: Any) -> Controller:
    """A controller by backend name (``"analytical"`` or ``"qp"``); options go to its class.

    An option the backend does not take is an :class:`~gproj_qp.errors.InputError` that
    names it, says which backend takes it, and lists the valid ones."""
    valid = option_names(backend)
    bad = sorted(set(options) - set(valid))
    if bad:
        others = [b for b in BACKENDS if b != backend and set(bad) <= set(option_names(b))]
        hint = f" (it is an option of the {others[0]!r} backend)" if others else ""
        raise InputError(
            f"option(s) {bad} do not apply to the {backend!r} backend{hint}; its options are {list(valid)}"
        )
    if backend == "analytical":
        return AnalyticalController(robot, stack, **options)
    return QPController(robot, stack, **options)
