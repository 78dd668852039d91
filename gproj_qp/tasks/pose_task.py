"""6-D pose of a frame: position [m] rows first, SO(3) orientation [rad] rows second."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..trajectories import Trajectory, as_trajectory, sample_target
from ..validation import readonly
from .base import Task, TaskTerms
from .orientation_task import as_rotation

if TYPE_CHECKING:
    from ..robot import Robot
    from ..state import RobotState

__all__ = ["PoseTask"]


class PoseTask(Task):
    """Track a frame's pose: ``e = [p_d - p; log(R_d R^T)]`` (world axes, decoupled
    position and orientation errors), ``J`` the 6 x n frame Jacobian in
    LOCAL_WORLD_ALIGNED. Gains are 6-D: scalars, 6 diagonal entries or 6 x 6 matrices
    (units N/m and N m/rad for kp)."""

    units = "m | rad"
    unit_groups = (3, 3)

    def __init__(self, name: str, robot: Robot, frame: str, position: Any, rotation: Any, **gains: Any) -> None:
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        super().__init__(name, 6, **gains)
        self.target = position
        self.target_rotation = rotation
        self._zero3 = np.zeros(3)
        self._finish_init(robot)

    @property
    def target(self) -> Trajectory:
        """The position target (a :class:`~gproj_qp.Trajectory`); assign a point or a trajectory to replace it."""
        return self._target

    @target.setter
    def target(self, value: Any) -> None:
        self._target = as_trajectory(value, 3, f"task {self.name!r}: position")
        self._touch()

    @property
    def target_rotation(self) -> np.ndarray:
        """The target rotation (3 x 3, frame to world); assign a matrix or a quaternion (w, x, y, z)."""
        return self._target_rotation

    @target_rotation.setter
    def target_rotation(self, value: Any) -> None:
        self._target_rotation = readonly(as_rotation(value, f"task {self.name!r}: rotation"))
        self._touch()

    def compute(self, state: RobotState, t: float, *, with_drift: bool = False) -> TaskTerms:
        pd, vd, ad = sample_target(self.target, t, f"task {self.name!r}: target")
        fid = self.frame_id
        p, R = state.frame_pose(fid)
        J = state.frame_jacobian(fid)
        vel = J @ state.dq
        e = np.concatenate([pd - p, pin.log3(self.target_rotation @ R.T)])
        de = np.concatenate([vd - vel[:3], -vel[3:]])
        drift = state.frame_drift(fid) if with_drift else None
        return TaskTerms(e, de, J, drift, np.concatenate([ad, self._zero3]))

    def desired(self, t: float) -> np.ndarray:
        return np.concatenate([self.target.position(t), pin.log3(self.target_rotation)])
