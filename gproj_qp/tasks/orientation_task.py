"""3-D orientation of a frame: SO(3) log error in world axes, target a rotation."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..errors import InputError
from ..validation import readonly
from .base import Task, TaskTerms

if TYPE_CHECKING:
    from ..robot import Robot
    from ..state import RobotState

__all__ = ["OrientationTask", "as_rotation"]


def as_rotation(value: Any, name: str) -> np.ndarray:
    """A rotation matrix from a 3 x 3 matrix or a unit quaternion ``(w, x, y, z)``."""
    arr = np.array(value, dtype=float)
    if arr.shape == (4,):
        nrm = np.linalg.norm(arr)
        if not np.isfinite(nrm) or abs(nrm - 1.0) > 1e-6:
            raise InputError(f"{name}: a quaternion (w, x, y, z) must have unit norm, got {arr.tolist()}")
        w, x, y, z = arr / nrm
        arr = pin.Quaternion(w, x, y, z).toRotationMatrix()
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise InputError(
            f"{name}: expected a 3 x 3 rotation matrix or a quaternion (w, x, y, z), got shape {arr.shape}"
        )
    if not np.allclose(arr.T @ arr, np.eye(3), atol=1e-6) or np.linalg.det(arr) < 0:
        raise InputError(f"{name}: the matrix is not a rotation (R^T R != I or det R < 0)")
    return arr


class OrientationTask(Task):
    """Track a frame's orientation: ``e = log(R_d R^T)`` [rad], a rotation vector in world
    axes; ``de = -w`` (the target is fixed), ``J`` the angular rows of the frame Jacobian
    (LOCAL_WORLD_ALIGNED). Gains: kp [N m/rad], kd [N m s/rad]; accel_kp, accel_kd."""

    units = "rad"

    def __init__(self, name: str, robot: Robot, frame: str, target: Any, **gains: Any) -> None:
        self.frame = frame
        self.frame_id = robot.frame_id(frame)
        super().__init__(name, 3, **gains)
        self.target_rotation = target
        self._zero = readonly(np.zeros(3))
        self._finish_init(robot)

    @property
    def target_rotation(self) -> np.ndarray:
        """The target rotation (3 x 3, frame to world); assign a matrix or a quaternion (w, x, y, z)."""
        return self._target_rotation

    @target_rotation.setter
    def target_rotation(self, value: Any) -> None:
        self._target_rotation = readonly(as_rotation(value, f"task {self.name!r}: target"))
        self._touch()

    def compute(self, state: RobotState, t: float, *, with_drift: bool = False) -> TaskTerms:
        fid = self.frame_id
        R = state.frame_rotation(fid)
        J = state.frame_jacobian(fid)[3:]
        e = pin.log3(self.target_rotation @ R.T)
        de = -(J @ state.dq)
        drift = state.frame_drift(fid)[3:] if with_drift else None
        return TaskTerms(e, de, J, drift, self._zero)

    def desired(self, t: float) -> np.ndarray:
        return pin.log3(self.target_rotation)
