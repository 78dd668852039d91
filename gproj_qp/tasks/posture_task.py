"""Joint posture task: all joints or a named subset, target in [rad]."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import DuplicateNameError
from ..trajectories import Trajectory, as_trajectory, sample_target
from ..validation import readonly
from .base import Task, TaskTerms

if TYPE_CHECKING:
    from ..robot import Robot
    from ..state import RobotState

__all__ = ["PostureTask"]


class PostureTask(Task):
    """Track joint positions: ``e = q_d - q`` [rad] on the selected joints.

    Args:
        robot: the robot (for joint names and the default target ``q0``).
        target: joint positions [rad] of the selected joints, or a :class:`Trajectory`
            of that dimension; default the robot's ``q0``.
        joints: joint names (default all actuated joints); ``J`` is the matching rows of the
            identity (a floating base's 6 columns are zero).
        kp [N m/rad], kd [N m s/rad]; accel_kp [1/s^2], accel_kd [1/s]: see :class:`Task`.
    """

    units = "rad"
    default_bandwidth = 3.0
    auto_mobility_floor = 0.0  # M is invertible: every joint gets its own inertia

    def __init__(
        self,
        name: str,
        robot: Robot,
        target: Any = None,
        *,
        joints: Sequence[str] | None = None,
        **gains: Any,
    ) -> None:
        names = list(robot.joint_names if joints is None else joints)
        if len(set(names)) != len(names):
            raise DuplicateNameError(f"task {name!r}: joints {names} name a joint twice")
        self.joints = tuple(names)
        #: the joints' indices among the actuated joints, in q and in v (after a floating base's 7 and 6)
        self.indices = np.array([robot.joint_index(j) for j in names], dtype=int)
        self.q_indices = robot.joint_q_index[self.indices]
        self.v_indices = robot.joint_v_index[self.indices]
        super().__init__(name, len(names), **gains)
        if target is None:
            target = robot.q0[self.q_indices]
        self.target = target
        J = np.zeros((self.dim, robot.nv))
        J[np.arange(self.dim), self.v_indices] = 1.0
        self._J = readonly(J)
        self._zero = readonly(np.zeros(self.dim))
        self._all = self.dim == robot.nv and np.array_equal(self.indices, np.arange(robot.nv))
        self._finish_init(robot)

    @property
    def target(self) -> Trajectory:
        """The target (a :class:`~gproj_qp.Trajectory`); assign a point or a trajectory to replace it."""
        return self._target

    @target.setter
    def target(self, value: Any) -> None:
        self._target = as_trajectory(value, self.dim, f"task {self.name!r}: target")
        self._touch()

    def compute(self, state: RobotState, t: float, *, with_drift: bool = False) -> TaskTerms:
        qd, vd, ad = sample_target(self.target, t, f"task {self.name!r}: target")
        if self._all:
            e = qd - state.q
            de = vd - state.dq
        else:
            e = qd - state.q[self.q_indices]
            de = vd - state.dq[self.v_indices]
        return TaskTerms(e, de, self._J, self._zero if with_drift else None, ad)

    def desired(self, t: float) -> np.ndarray:
        return self.target.position(t)
