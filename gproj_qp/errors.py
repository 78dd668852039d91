"""The package's exception hierarchy.

Every error raised on purpose by gproj_qp derives from :class:`GprojError`. Each message
names what was wrong and what was expected; lookups of names list the valid options.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

__all__ = [
    "ControlFault",
    "DuplicateNameError",
    "GainError",
    "GprojError",
    "InputError",
    "ModelError",
    "NonFiniteError",
    "PriorityCycleError",
    "PriorityError",
    "RangeError",
    "ScenarioError",
    "ScheduleError",
    "ShapeError",
    "SolverError",
    "SolverNotFoundError",
    "SweepError",
    "UnknownBackendError",
    "UnknownFrameError",
    "UnknownNameError",
    "UnknownRobotError",
    "UnknownScenarioError",
    "UnknownTaskError",
]


class GprojError(Exception):
    """Root of every error raised by gproj_qp."""


class InputError(GprojError, ValueError):
    """A value given by the user is invalid (shape, finiteness, range, type...)."""


class ShapeError(InputError):
    """An array does not have the expected shape."""


class NonFiniteError(InputError):
    """An array contains NaN or infinity where finite values are required."""


class RangeError(InputError):
    """A value lies outside its admissible range."""


class GainError(InputError):
    """A gain is negative, not symmetric, not positive definite or of the wrong size."""


class DuplicateNameError(InputError):
    """A name that must be unique is used twice."""


class PriorityError(InputError):
    """A priority matrix or a priority operation is invalid."""


class PriorityCycleError(PriorityError):
    """Strict priority relations contradict each other (a cycle such as a > b > a)."""


class ScheduleError(InputError):
    """A priority schedule is inconsistent (overlapping transitions, time going back)."""


class ScenarioError(InputError):
    """A scenario file is invalid; the message names the file, the entry and the fault."""

    def __init__(self, message: str, *, path: Any = None, entry: str | None = None) -> None:
        prefix = ""
        if path is not None:
            prefix += f"{path}: "
        if entry:
            prefix += f"[{entry}] "
        super().__init__(prefix + message)
        self.path = path
        self.entry = entry


class SweepError(ScenarioError):
    """A sweep spec or a sweep's output folder cannot be used; the message names the file,
    the entry and the fault."""


class ModelError(GprojError):
    """A robot model file cannot be used (unsupported joints, missing actuators...)."""


class UnknownNameError(GprojError, LookupError):
    """A name does not refer to anything known; ``valid`` lists the known names."""

    kind = "name"

    def __init__(self, name: str, valid: Iterable[str], *, what: str | None = None, hint: str | None = None) -> None:
        self.name = name
        self.valid = tuple(valid)
        kind = what or self.kind
        options = ", ".join(repr(v) for v in self.valid) if self.valid else "(none)"
        message = f"unknown {kind} {name!r}; valid {kind}s are: {options}"
        super().__init__(message if hint is None else f"{message}; {hint}")

    def __str__(self) -> str:  # LookupError subclasses would otherwise quote the message
        return str(self.args[0])


class UnknownFrameError(UnknownNameError):
    kind = "frame"


class UnknownTaskError(UnknownNameError):
    kind = "task"


class UnknownRobotError(UnknownNameError):
    kind = "robot"


class UnknownScenarioError(UnknownNameError):
    kind = "scenario"


class UnknownBackendError(UnknownNameError):
    kind = "backend"


class SolverNotFoundError(UnknownNameError):
    kind = "solver"


class SolverError(GprojError, RuntimeError):
    """A QP solver failed; carries the problem and whatever result it returned."""

    def __init__(self, message: str, *, problem: Any = None, result: Any = None) -> None:
        super().__init__(message)
        self.problem = problem
        self.result = result


class ControlFault(GprojError, RuntimeError):
    """A control cycle could not produce a valid torque (raised when fallbacks are off)."""

    def __init__(self, message: str, *, result: Any = None) -> None:
        super().__init__(message)
        self.result = result
