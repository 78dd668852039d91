"""Controllers: the analytical reference (paper eq. 5) and the QP backend (the arm's QP,
or the whole-body QP for a floating-base robot)."""

from __future__ import annotations

from typing import Any

from ..errors import InputError, UnknownBackendError
from .analytical import AnalyticalController
from .base import Controller, ControlResult
from .joint_limits import JointLimitBounds
from .qp_controller import FORMULATIONS, LinearConstraint, QPController
from .qp_problem import QPProblem, QPSolution
from .solvers import QPSolver, available_solvers, make_solver
from .wholebody import WholeBodyController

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
    "WholeBodyController",
    "available_solvers",
    "make_controller",
    "make_solver",
    "option_names",
]

BACKENDS = ("analytical", "qp")


def option_names(backend: str, *, floating: bool = False) -> tuple[str, ...]:
    """The keyword options a backend's controller accepts (its own and every backend's);
    ``floating``: for a floating-base robot (the whole-body QP)."""
    import inspect

    classes = {"analytical": AnalyticalController, "qp": WholeBodyController if floating else QPController}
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
    floating = bool(getattr(robot, "floating", False))
    valid = option_names(backend, floating=floating)
    bad = sorted(set(options) - set(valid))
    if bad:
        others = [b for b in BACKENDS if b != backend and set(bad) <= set(option_names(b, floating=floating))]
        hint = f" (it is an option of the {others[0]!r} backend)" if others else ""
        raise InputError(
            f"option(s) {bad} do not apply to the {backend!r} backend{hint}; its options are {list(valid)}"
        )
    if backend == "analytical":
        return AnalyticalController(robot, stack, **options)
    if floating:
        return WholeBodyController(robot, stack, **options)
    return QPController(robot, stack, **options)
