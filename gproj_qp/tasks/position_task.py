"""3-D position of a frame's origin (or some of its world axes), target in [m]."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import InputError
from ..trajectories import Trajectory, as_trajectory, sample_target
from .base import Task, TaskTerms

if TYPE_CHECKING:
    from ..robot import Robot
    from ..state import RobotState

__all__ = ["PositionTask"]

_AXES = {"x": 0, "y": 1, "z": 2}


def parse_axes(axes: str, task: str) -> np.ndarray:
    if not isinstance(axes, str) or not axes or any(a not in _AXES for a in axes) or len(set(axes)) != len(axes):
        raise InputError(f"task {task!r}: axes must be distinct letters of 'xyz', got {axes!r}")
    return np.array([_AXES[a] for a in axes], dtype=int)


class PositionTask(Task):
    """Track the world position of a frame origin: ``e = p_d - p`` [m].

    Args:
        robot: the robot; ``frame`` must be one of ``robot.frame_names``.
        frame: frame (site, body or joint frame) whose origin is controlled.
        target: a 3-D point [m] in the world frame, or a 3-D :class:`Trajectory`.
        axes: world axes controlled, e.g. ``"xz"`` (default all three).
        kp [N/m], kd [N s/m]; accel_kp [1/s^2], accel_kd [1/s]: see :class:`Task`.
    """

    units = "m"

    def __init__(self, name: str, robot: Robot, frame: str, target: Any, *, axes: str = "xyz", **gains: Any) -> None:
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        self.axes = axes
        self.rows = parse_axes(axes, name)
        super().__init__(name, len(self.rows), **gains)
        self.target = target
        self._full = len(self.rows) == 3
        self._finish_init(robot)

    @property
    def target(self) -> Trajectory:
        """The target (a :class:`~gproj_qp.Trajectory`); assign a point or a trajectory to replace it."""
        return self._target

    @target.setter
    def target(self, value: Any) -> None:
        self._target = as_trajectory(value, 3, f"task {self.name!r}: target")
        self._touch()

    def compute(self, state: RobotState, t: float, *, with_drift: bool = False) -> TaskTerms:
        pd, vd, ad = sample_target(self.target, t, f"task {self.name!r}: target")
        fid = self.frame_id
        p = state.frame_position(fid)
        J6 = state.frame_jacobian(fid)
        J = J6[:3]
        v = J @ state.dq
        drift = state.frame_drift(fid)[:3] if with_drift else None
        if self._full:
            return TaskTerms(pd - p, vd - v, J, drift, ad)
        r = self.rows
        return TaskTerms((pd - p)[r], (vd - v)[r], J[r], None if drift is None else drift[r], ad[r])

    def desired(self, t: float) -> np.ndarray:
        return self.target.position(t)[self.rows]
