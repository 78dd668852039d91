"""gproj_qp: hierarchical whole-body torque control with the generalized projector.

Strict and soft priorities, continuous priority transitions and priority networks
(Liu, Hak, Padois, ICRA 2015), in an analytical controller (paper eq. 5) and in QPs that
respect torque and joint limits.
"""

__version__ = "0.2.0"

import os as _os
import sys as _sys

# MuJoCo picks its OpenGL backend when it is imported. On a headless Linux machine (no
# display) render offscreen with EGL unless the user chose a backend.
if (
    _sys.platform.startswith("linux")
    and "MUJOCO_GL" not in _os.environ
    and not _os.environ.get("DISPLAY")
    and not _os.environ.get("WAYLAND_DISPLAY")
):
    _os.environ["MUJOCO_GL"] = "egl"

from .contacts import Contact
from .controllers import AnalyticalController, ControlResult, QPController, WholeBodyController, make_controller
from .controllers.export import export_controller
from .errors import (
    ControlFault,
    DuplicateNameError,
    GainError,
    GprojError,
    InputError,
    ModelError,
    NonFiniteError,
    PriorityCycleError,
    PriorityError,
    RangeError,
    ScenarioError,
    ScheduleError,
    ShapeError,
    SolverError,
    SolverNotFoundError,
    SweepError,
    UnknownBackendError,
    UnknownFrameError,
    UnknownNameError,
    UnknownRobotError,
    UnknownScenarioError,
    UnknownTaskError,
)
from .gains import auto_gains, gain_margins
from .priority import PriorityMatrix
from .projector import StackProjector, generalized_projector, task_projectors
from .robot import ModelAgreement, Robot, available_robots, load_robot
from .stack import TaskStack
from .state import RobotState
from .tasks import CoMTask, Gain, OrientationTask, PoseTask, PositionTask, PostureTask, Task, TaskTerms
from .trajectories import ConstantTarget, Lemniscate, MinimumJerk, Trajectory, Waypoints
from .transitions import Phase, PrioritySchedule, PriorityTransition, transition_profile

# the harness (scenarios, the simulation, sweeps) is imported when first named: a program
# that only controls a robot does not load it
_HARNESS = {
    "Scenario": "scenario",
    "available_scenarios": "scenario",
    "load_scenario": "scenario",
    "PlantMismatch": "simulation",
    "Simulation": "simulation",
    "load_sweep": "sweep",
    "run_sweep": "sweep",
}


def __getattr__(name: str):
    import importlib
    import importlib.util

    module = _HARNESS.get(name)
    if module is None:
        if not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
            return importlib.import_module(f".{name}", __name__)  # a submodule not imported yet (gproj_qp.sweep)
        raise AttributeError(f"module 'gproj_qp' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HARNESS))


__all__ = [
    "AnalyticalController",
    "CoMTask",
    "ConstantTarget",
    "Contact",
    "ControlFault",
    "ControlResult",
    "DuplicateNameError",
    "Gain",
    "GainError",
    "GprojError",
    "InputError",
    "Lemniscate",
    "MinimumJerk",
    "ModelAgreement",
    "ModelError",
    "NonFiniteError",
    "OrientationTask",
    "Phase",
    "PlantMismatch",
    "PoseTask",
    "PositionTask",
    "PostureTask",
    "PriorityCycleError",
    "PriorityError",
    "PriorityMatrix",
    "PrioritySchedule",
    "PriorityTransition",
    "QPController",
    "RangeError",
    "Robot",
    "RobotState",
    "Scenario",
    "ScenarioError",
    "ScheduleError",
    "ShapeError",
    "Simulation",
    "SolverError",
    "SolverNotFoundError",
    "StackProjector",
    "SweepError",
    "Task",
    "TaskStack",
    "TaskTerms",
    "Trajectory",
    "UnknownBackendError",
    "UnknownFrameError",
    "UnknownNameError",
    "UnknownRobotError",
    "UnknownScenarioError",
    "UnknownTaskError",
    "Waypoints",
    "WholeBodyController",
    "__version__",
    "auto_gains",
    "available_robots",
    "available_scenarios",
    "export_controller",
    "gain_margins",
    "generalized_projector",
    "load_robot",
    "load_scenario",
    "load_sweep",
    "make_controller",
    "run_sweep",
    "task_projectors",
    "transition_profile",
]
