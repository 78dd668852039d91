"""Tasks: posture, position, orientation, pose and centre of mass, on the common :class:`Task` contract."""

from .base import Gain, Task, TaskTerms
from .com_task import CoMTask
from .orientation_task import OrientationTask
from .pose_task import PoseTask
from .position_task import PositionTask
from .posture_task import PostureTask

__all__ = ["CoMTask", "Gain", "OrientationTask", "PoseTask", "PositionTask", "PostureTask", "Task", "TaskTerms"]
