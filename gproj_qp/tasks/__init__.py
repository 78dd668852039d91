"""Tasks: posture, position, orientation and pose, on the common :class:`Task` contract."""

from .base import Gain, Task, TaskTerms
from .orientation_task import OrientationTask
from .pose_task import PoseTask
from .position_task import PositionTask
from .posture_task import PostureTask

__all__ = ["Gain", "OrientationTask", "PoseTask", "PositionTask", "PostureTask", "Task", "TaskTerms"]
