"""The centre of mass: 3-D position (or some of its world axes), target in [m]."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..trajectories import Trajectory, as_trajectory, sample_target
from .base import Task, TaskTerms
from .position_task import parse_axes

if TYPE_CHECKING:
    from ..robot import Robot
    from ..state import RobotState

__all__ = ["CoMTask"]


class CoMTask(Task):
    """Track the robot's centre of mass: ``e = c_d - c`` [m], world frame, with
    ``J = J_com`` (3 x nv, Pinocchio's ``jacobianCenterOfMass``).

    Args:
        robot: the robot (floating base or not).
        target: a 3-D point [m] or a 3-D :class:`Trajectory`; default the centre of mass at
            the robot's ``q0``.
        axes: world axes controlled, e.g. ``"xy"`` (the ground projection).
        kp [N/m], kd [N s/m]; accel_kp [1/s^2], accel_kd [1/s]: see :class:`Task`.
    """

    units = "m"
    default_bandwidth = 6.0

    def __init__(self, name: str, robot: Robot, target: Any = None, *, axes: str = "xyz", **gains: Any) -> None:
        self.axes = axes
        self.rows = parse_axes(axes, name)
        super().__init__(name, len(self.rows), **gains)
        self.target = robot.state().com()[0].copy() if target is None else target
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
        cd, vd, ad = sample_target(self.target, t, f"task {self.name!r}: target")
        c, J, v = state.com()
        drift = state.com_drift() if with_drift else None
        if self._full:
            return TaskTerms(cd - c, vd - v, J, drift, ad)
        r = self.rows
        return TaskTerms((cd - c)[r], (vd - v)[r], J[r], None if drift is None else drift[r], ad[r])

    def desired(self, t: float) -> np.ndarray:
        return self.target.position(t)[self.rows]
